"""jcbf.config validates every field on construction: a bad value is an InputError whose
one-line message names the field and the allowed range (the CLIs rename the field to its
flag, tests/test_cli_errors.py); a good value is kept as given."""

from __future__ import annotations

import math

import pytest

from jcbf.common.errors import InputError
from jcbf.config import (
    APGConfig,
    ControllerConfig,
    PerceptionConfig,
    PolicyConfig,
    PPOConfig,
    TrainConfig,
)

BAD = [
    # (config class, field, bad value, the whole message)
    (ControllerConfig, "dt", 0, "dt must be a finite number > 0, got 0"),
    (ControllerConfig, "sigma", math.nan, "sigma must be a finite number > 0, got nan"),
    (ControllerConfig, "goal_tol", -0.1, "goal_tol must be a finite number > 0, got -0.1"),
    (ControllerConfig, "u_max", "0.5", "u_max must be a number, got '0.5'"),
    (ControllerConfig, "xi", None, "xi must be a finite number > 0, got None"),
    (ControllerConfig, "beta", -1.0, "beta must be a finite number >= 0, got -1.0"),
    (ControllerConfig, "collision_penalty", math.inf,
     "collision_penalty must be a finite number >= 0, got inf"),
    (ControllerConfig, "neighbour_model", "x",
     "neighbour_model must be one of ('velocity', 'reciprocal'), got 'x'"),
    (ControllerConfig, "cell_capacity", 0, "cell_capacity must be an integer >= 1, got 0"),
    (PerceptionConfig, "delay", -1, "delay must be an integer >= 0, got -1"),
    (PerceptionConfig, "delay", 1.5, "delay must be an integer >= 0, got 1.5"),
    (PerceptionConfig, "delay", True, "delay must be an integer >= 0, got True"),
    (PolicyConfig, "hidden", 0, "hidden must be an integer >= 1, got 0"),
    (PolicyConfig, "max_obstacle_neighbours", 0,
     "max_obstacle_neighbours must be an integer >= 1, got 0"),
    (PPOConfig, "learning_rate", 0.0, "learning_rate must be a finite number > 0, got 0.0"),
    (PPOConfig, "reward_scale", math.nan, "reward_scale must be a finite number > 0, got nan"),
    (PPOConfig, "ent_coef", -0.01, "ent_coef must be a finite number >= 0, got -0.01"),
    (PPOConfig, "gamma", 1.5, "gamma must be in [0.0, 1.0], got 1.5"),
    (APGConfig, "critic_learning_rate", -1e-3,
     "critic_learning_rate must be a finite number > 0, got -0.001"),
    (APGConfig, "horizon", 0, "horizon must be an integer >= 1, got 0"),
    (TrainConfig, "updates", 0, "updates must be an integer >= 1, got 0"),
]


@pytest.mark.parametrize("cls, field, value, message", BAD,
                         ids=[f"{c[0].__name__}.{c[1]}={c[2]!r}" for c in BAD])
def test_a_bad_field_is_named_with_its_range(cls, field, value, message):
    with pytest.raises(InputError) as err:
        cls(**{field: value})
    assert str(err.value) == message
    assert err.value.field == field  # what the CLIs rename to the flag


def test_good_values_are_kept_as_given():
    # Integers and the bounds themselves are accepted, and not converted.
    config = ControllerConfig(dt=1, beta=0, collision_penalty=0.0)
    assert (config.dt, config.beta) == (1, 0) and isinstance(config.dt, int)
    assert PPOConfig(ent_coef=0, vf_coef=0.0).ent_coef == 0
    assert PerceptionConfig(delay=0).delay == 0
    assert APGConfig(reward_scale=2).reward_scale == 2
