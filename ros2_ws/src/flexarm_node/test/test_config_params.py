"""config_params: vector fields (the linkage pivots, the tracker pose) as double arrays."""

import dataclasses

import pytest

from flexarm_node.config_params import ConfigError, from_parameters, param_specs, to_parameters


@dataclasses.dataclass(frozen=True)
class _Pose:
    translation: tuple = (0.0, 0.0, 0.0)


def test_vector_field_is_a_double_array_of_its_length():
    spec = param_specs(_Pose)["translation"]
    assert to_parameters(_Pose()) == {"translation": [0.0, 0.0, 0.0]}
    assert from_parameters(_Pose(), {"translation": [1, 2.5, -3]}).translation == (1.0, 2.5, -3.0)
    for bad in ([1.0, 2.0], [1.0, float("nan"), 0.0], "abc", 3.0):
        with pytest.raises(ConfigError, match="translation"):
            spec.check(bad)
