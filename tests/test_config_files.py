"""One home for configuration (issue 11, item 3), ROS-free checks.

* every ROS parameter of the controller and planner is derived from their config
  dataclasses, with today's names;
* YAML files (package configs, profiles, graph configs' node overrides) hold only
  deviations: a key that repeats its dataclass default fails here;
* the effective parameters of the graphs' controller and planner nodes are what
  they were before the derivation (tests/data/graph_parameters.json, read from the
  running nodes before the change), and what the plain-Python config functions give.
"""

from __future__ import annotations

import json
import math

import pytest
from graph_params import GRAPH_NODES, GRAPH_PROFILE

from conftest import REPO_ROOT
from flexarm_bringup.effective import effective_config
from flexarm_bringup.graph import available_graphs, load_graph, node_parameters
from flexarm_control import config as CC
from flexarm_control.core import ControllerConfig
from flexarm_node.config_params import (
    ConfigError,
    from_parameters,
    param_specs,
    read_params_files,
    repeated_defaults,
    to_parameters,
)
from flexarm_planner.config import PlannerConfig, planner_config, planner_profile_files
from flexarm_planner.planners import planner_kinds

GOLDEN = json.loads((REPO_ROOT / "tests" / "data" / "graph_parameters.json").read_text())


def _specs(law="pde"):
    core, node = CC.defaults(law)
    return {**param_specs(core), **param_specs(node)}


def test_parameter_names_are_todays():
    assert set(_specs()) == set(GOLDEN["sim_full/pde_controller"])
    assert set(param_specs(PlannerConfig())) == set(GOLDEN["sim_full/sac_planner"])
    assert set(param_specs(PlannerConfig())["planner"].choices) == set(planner_kinds())


def test_dataclasses_carry_the_shipped_values_and_paper_is_a_profile():
    cfg = ControllerConfig()
    assert (cfg.gains.K_p, cfg.gains.K_d, cfg.delay_steps, cfg.sigma_bias) == (12000.0, 3000.0, 3, 3e4)
    assert CC.controller_config() == cfg
    paper = CC.controller_config("paper")
    assert (paper.gains.K_p, paper.gains.K_d, paper.delay_steps) == (12000.0, 15000.0, 1)
    hyd = CC.controller_config(["hydraulic"])
    assert (hyd.actuation, hyd.sigma_bias) == ("hydraulic", 3000.0)
    assert CC.controller_config("lockstep").sigma_bias == 0.0
    assert CC.controller_node_config("lockstep").loop_mode == "sensor"
    with pytest.raises(ValueError, match="unknown controller profile"):
        CC.controller_config("fast")


def test_round_trip_and_unit_conversions():
    cfg = ControllerConfig()
    p = to_parameters(cfg)
    assert p["rate_hz"] == 1000.0 and p["safety.theta_margin_deg"] == 2.0 and p["safety.tip_loss_limit"] == 0.0
    assert p["interp.max_speed_deg_s"] == 30.0
    assert from_parameters(cfg, p) == cfg
    c2 = from_parameters(
        cfg,
        {
            "safety.theta_max_deg": 80.0,
            "safety.tip_loss_limit": 2.0,
            "rate_hz": 500.0,
            "force_loop.k_p": 1e-4,
            "K_d": 4000.0,
        },
    )
    assert c2.limits.theta_max == pytest.approx(math.radians(80.0)) and c2.limits.tip_loss_limit == 2.0
    assert c2.dt == pytest.approx(2e-3) and c2.force_loop.k_p == 1e-4 and c2.gains.K_d == 4000.0
    assert c2.limits.theta_min == cfg.limits.theta_min  # untouched fields stay


@pytest.mark.parametrize(
    "values, why",
    [
        ({"K_d": 2e7}, r"K_d = .* outside \[0.0, 10000000.0\]"),
        ({"law": "lqr"}, r"law must be one of \['pde', 'pid'\]"),
        ({"n_modes": 2.0}, "n_modes must be an integer"),
        ({"safety.tau_limit": "big"}, "must be a number"),
        ({"K_dd": 1.0}, r"unknown parameter\(s\) \['K_dd'\]"),
    ],
)
def test_refusals_name_the_parameter(values, why):
    with pytest.raises(ConfigError, match=why):
        CC.split_parameters(values)


def test_gain_checks_still_refuse():
    with pytest.raises(ValueError, match=r"alpha\*I_m < K_d"):
        CC.controller_config(overrides={"K_d": 10.0})
    with pytest.raises(ValueError, match="I_m >= "):  # the paper's K_d with the shipped 3-cycle delay
        CC.controller_config(overrides={"K_d": 15000.0})
    with pytest.raises(ValueError, match="10 Hz"):
        planner_config(overrides={"rate_hz": 20.0})


def _yaml_files():
    ctrl = CC.profile_files(CC.PROFILES)
    plan = planner_profile_files(("lockstep",))
    return [
        pytest.param(f, n, CC.defaults(n[:3]), id=f"{f.name}:{n}")
        for f in ctrl
        for n in ("pde_controller", "pid_controller")
    ] + [pytest.param(f, "sac_planner", (PlannerConfig(),), id=f"{f.name}:sac_planner") for f in plan]


@pytest.mark.parametrize("path, node, configs", _yaml_files())
def test_yaml_holds_only_deviations(path, node, configs):
    values = read_params_files([path], node)
    repeats = {}
    for c in configs:
        repeats.update(repeated_defaults(c, values))
    assert not repeats, f"{path.name} repeats the dataclass defaults of {sorted(repeats)}: delete those keys"
    known = set().union(*(param_specs(c) for c in configs)) | {"use_sim_time"}
    assert set(values) <= known, f"{path.name}: unknown keys {sorted(set(values) - known)}"


def test_training_config_env_holds_only_deviations():
    import dataclasses

    from flexarm_planner.config import load_training_config
    from flexarm_planner.env import EnvConfig

    env = load_training_config()["env"]
    defaults = dataclasses.asdict(EnvConfig())
    repeats = sorted(k for k, v in env.items() if k in defaults and v == defaults[k])
    assert not repeats, f"sac_paper.yaml env repeats the EnvConfig defaults of {repeats}"


def test_graph_overrides_hold_only_deviations():
    checked = 0
    for name in available_graphs():
        g = load_graph(name)
        for spec in g.nodes:
            if spec.package not in ("flexarm_control", "flexarm_planner"):
                continue
            law = "pid" if spec.executable == "pid_controller" else "pde"
            configs = CC.defaults(law) if spec.package == "flexarm_control" else (PlannerConfig(),)
            over = {**g.global_parameters, **spec.overrides}
            for c in configs:
                assert not repeated_defaults(c, over), f"graph {name}, node {spec.name}: overrides repeat defaults"
            checked += 1
            # bringup's shared lockstep.yaml must not carry controller/planner settings
            # (they are the packages' lockstep profiles)
            for ref in spec.parameters:
                assert not ref.startswith("flexarm_bringup/"), (name, spec.name, ref)
    assert checked >= 6


def test_every_graph_node_is_pinned():
    assert sorted(GOLDEN) == sorted(f"{g}/{n}" for g, n in GRAPH_NODES)


@pytest.mark.parametrize("key", sorted(GOLDEN))
def test_graph_parameters_unchanged_and_equal_to_config_functions(key):
    graph, node = key.split("/")
    profile = GRAPH_PROFILE.get(graph)
    law = "pid" if node == "pid_controller" else "pde"
    if node == "sac_planner":
        eff = to_parameters(from_parameters(PlannerConfig(), node_parameters(graph, node)))
        assert eff == to_parameters(planner_config("lockstep" if graph.endswith("lockstep") else None))
        assert to_parameters(effective_config(graph, node)) == eff
    else:
        core, nc = CC.split_parameters(node_parameters(graph, node), law)
        eff = {**to_parameters(core), **to_parameters(nc)}
        assert eff == CC.controller_parameters(profile, law=law)
        assert effective_config(graph, node) == CC.controller_config(profile, law=law)
    want = GOLDEN[key]
    assert {k: (v, type(v)) for k, v in eff.items()} == {k: (v, type(v)) for k, v in want.items()}
