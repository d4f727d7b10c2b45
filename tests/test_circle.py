"""The antipodal circle swap (jcbf.scenarios.circle), checked by hand geometry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jcbf.scenarios import ScenarioError, circle_name, circle_scenario, get_scenario
from jcbf.scenarios.circle import ANGLE_JITTER, PERTURB


@settings(max_examples=30, deadline=None)
@given(n=st.integers(3, 64), seed=st.integers(0, 2**31 - 1), extra=st.floats(1e-6, 3.0))
def test_starts_are_on_the_circle_goals_opposite_and_disks_apart(n, seed, extra):
    # The smallest radius that fits, plus some: the jittered neighbours never touch.
    spacing = 2 * np.pi / n
    need = 2 * 0.15 + 0.05 + 2 * np.sqrt(2) * PERTURB
    radius = need / (2 * np.sin(spacing * (1 - 2 * ANGLE_JITTER) / 2)) + extra
    s = circle_scenario(n, radius, seed)
    np.testing.assert_allclose(np.linalg.norm(s.starts, axis=1), radius, rtol=1e-12)
    np.testing.assert_allclose(s.goals, -s.starts)
    gaps = np.linalg.norm(s.starts[:, None] - s.starts[None], axis=-1) + np.eye(n) * 1e9
    assert gaps.min() >= 2 * 0.15 + 0.05 - 1e-9
    # Angles in increasing order, each within its jitter of an even spacing.
    angles = np.unwrap(np.arctan2(s.starts[:, 1], s.starts[:, 0]))
    steps = np.diff(angles)
    assert np.all(steps > spacing * (1 - 2 * ANGLE_JITTER) - 1e-9)
    assert np.all(steps < spacing * (1 + 2 * ANGLE_JITTER) + 1e-9)
    assert s.obstacles.shape == (0, 2) and s.perturb == PERTURB
    # The cap leaves time to cross the diameter at half the top speed, twice.
    assert s.max_steps * 0.05 * 0.5 >= 2 * 2 * radius


def test_the_name_round_trips_and_seeds_differ():
    s = get_scenario("circle(agents=8, radius=2, seed=3)")
    assert s.name == circle_name(8, 2.0, 3) == "circle(agents=8,radius=2,seed=3)"
    assert get_scenario(s.name).starts.tolist() == s.starts.tolist()
    assert not np.allclose(get_scenario("circle(agents=8,radius=2,seed=4)").starts, s.starts)


@pytest.mark.parametrize(("name", "words"), [
    ("circle(agents=32,radius=1,seed=0)", "radius 1 m is too small for 32 agents"),
    ("circle(agents=8,seed=0)", "missing key 'radius'"),
    ("circle(agents=8,radius=2,seed=0,obstacles=3)", "'obstacles=3' is not one of"),
    ("circle(agents=1,radius=2,seed=0)", "agents must be an integer >= 2"),
    ("circle(agents=8,radius=nan,seed=0)", "radius must be a finite number"),
    ("circle(agents=8,radius=2,seed=-1)", "seed"),
    ("circle[agents=8]", "not a circle layout name"),
])
def test_bad_names_are_one_line_errors(name, words):
    with pytest.raises(ScenarioError) as err:
        get_scenario(name)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_trainers_pad_an_obstacle_free_layout_with_one_masked_obstacle():
    from jcbf.model import env

    s = get_scenario("circle(agents=4,radius=2,seed=0)")
    plain = env.make_env_params(s)
    padded = env.training_env_params(s)
    assert plain.num_obstacles == 0 and padded.num_obstacles == 1
    assert not bool(padded.obstacle_mask[0])
    assert float(np.min(np.linalg.norm(np.asarray(padded.obstacles)[0]
                                       - np.asarray(padded.starts), axis=1))) > 100.0


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "apg"])
def test_training_on_a_layout_without_obstacles_checkpoints_and_resumes(algo, tmp_path):
    """Orbax cannot store empty arrays, and a -1 reshape of empty graph arrays is
    undefined: both broke training on obstacle-free layouts before."""
    from jcbf.cli import train

    flags = (["--num-steps", "8"] if algo == "ppo" else ["--algo", "apg", "--horizon", "8"])
    base = ["--scenario", "circle(agents=4,radius=2,seed=0)", "--num-envs", "8",
            "--eval-episodes", "0", "--no-progress", "--out", str(tmp_path / "run"), *flags]
    assert train.main([*base, "--updates", "1"]) == 0
    assert train.main([*base, "--updates", "2", "--resume"]) == 0
