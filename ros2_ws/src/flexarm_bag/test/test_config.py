"""config/recorder.yaml holds only what a user is meant to edit (as tests/test_config_files.py
checks the controller's and planner's files): a key that repeats a RecorderConfig default fails."""

from __future__ import annotations

from pathlib import Path

from flexarm_bag.recorder_core import RecorderConfig
from flexarm_node.config_params import param_specs, read_params_files, repeated_defaults

RECORDER_YAML = Path(__file__).resolve().parents[1] / "config" / "recorder.yaml"
# Listed on purpose although equal to the default (the interface table): the place to add topics,
# and tests/test_topic_contract.py checks the list against the contract.
EDITABLE = {"topics"}


def test_recorder_yaml_holds_only_deviations():
    values = read_params_files([RECORDER_YAML], "recorder")
    repeats = repeated_defaults(RecorderConfig(), values)
    assert not repeats, f"recorder.yaml repeats the RecorderConfig defaults of {sorted(repeats)}: delete those keys"
    known = set(param_specs(RecorderConfig())) | EDITABLE | {"use_sim_time"}
    assert set(values) <= known, f"recorder.yaml: unknown keys {sorted(set(values) - known)}"
