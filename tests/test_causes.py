"""Failure causes (jcbf.rollout.causes), each on a hand-built episode."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from conftest import make_scenario

from jcbf.model import env
from jcbf.policies import FixedCBF
from jcbf.rollout.causes import CAUSES, WINDOW, cause_counts, failure_causes
from jcbf.rollout.runner import compiled_policy_rollouts
from jcbf.rollout.scan import episode_keys

T = 60  # steps; the window is the last 40
R = 0.15  # agent radius
SIGMA = 2.0


def episode(starts, obstacles=((9.0, 9.0),)):
    """Every agent still at its start for T steps, feasible, nobody home."""
    starts = np.asarray(starts, np.float64)
    n = len(starts)
    return {"positions": np.repeat(starts[None], T + 1, axis=0),
            "feasible": np.ones((T, n), bool), "reached": np.zeros((T + 1, n), bool),
            "obstacles": np.asarray(obstacles, np.float64),
            "agent_radii": np.full(n, R), "obstacle_radii": np.full(len(obstacles), 0.5),
            "agent_mask": np.ones(n, bool), "obstacle_mask": np.ones(len(obstacles), bool),
            "num_steps": T}


def causes_of(ep, **kw):
    args = {k: jnp.asarray(v) for k, v in ep.items()}
    out = failure_causes(args["positions"], args["feasible"], args["reached"],
                         args["obstacles"], args["agent_radii"], args["obstacle_radii"],
                         SIGMA, args["agent_mask"], args["obstacle_mask"], args["num_steps"],
                         **kw)
    return [CAUSES[k] if k >= 0 else None for k in np.asarray(out)]


def test_trapped_deadlocked_and_the_sensing_radius():
    # 0 alone against a wall disk (with a home agent beside it): trapped. 1 and 2 wait for
    # each other: deadlocked. 3 is 5 m away from everyone: trapped too.
    ep = episode([[0.0, 0.0], [3.0, 0.0], [3.5, 0.0], [0.0, 5.0], [0.8, -0.5]],
                 obstacles=[[0.0, 0.66]])
    ep["reached"][:, 4] = True
    assert causes_of(ep) == ["trapped", "deadlocked", "deadlocked", "trapped", "reached"]


def test_moving_at_the_cap_and_blocked():
    ep = episode([[0.0, 0.0], [1.0, 0.0], [6.0, 0.0]])
    step = np.arange(T + 1)[:, None]
    ep["positions"][:, 1, 0] = 1.0 + 0.005 * step[:, 0]  # 0.2 m over the window: moving
    # 2 moved earlier but not in the last 40 steps: still, with nobody near: trapped.
    ep["positions"][: T - WINDOW, 2, 0] = np.linspace(5.0, 6.0, T - WINDOW)
    assert causes_of(ep) == ["blocked", "moving_at_cap", "trapped"]


def test_still_is_judged_by_net_displacement_not_path_length():
    ep = episode([[0.0, 0.0], [5.0, 5.0]])
    # Oscillating in place by 2.5 cm a step (a limit cycle): 1 m of path, no progress.
    ep["positions"][1::2, 0, 0] = 0.025
    assert causes_of(ep)[0] == "trapped"
    # A steady 2 cm over the window is progress.
    ep["positions"][:, 0, 0] = np.linspace(0.0, 0.03, T + 1)
    assert causes_of(ep)[0] == "moving_at_cap"


def test_infeasible_stall_and_collided_take_precedence():
    ep = episode([[0.0, 0.0], [0.25, 0.0], [4.0, 0.0], [8.0, 0.0]])
    ep["feasible"][T - 3, 2] = False  # inside the window
    ep["feasible"][2, 3] = False  # before the window: does not count
    # 0 and 1 overlap by 5 cm (deep) the whole time; 0 reaches anyway: collided.
    ep["reached"][-1, 0] = True
    assert causes_of(ep) == ["collided", "collided", "infeasible_stall", "trapped"]
    # A shallow overlap (0.5 mm) is not a collision; 1's only neighbour is home: trapped.
    ep["positions"][:, 1, 0] = 0.3 - 0.0005
    assert causes_of(ep)[:2] == ["reached", "trapped"]


def test_padding_the_real_length_and_counts():
    ep = episode([[0.0, 0.0], [0.1, 0.0], [5.0, 0.0]])
    ep["agent_mask"][1] = False  # padding overlaps agent 0: ignored
    ep["num_steps"] = 20  # shorter than the window: judged over its 20 steps
    ep["positions"][25:, 2, 0] = 7.0  # a jump after the end: ignored
    ep["reached"][20, 2] = True
    out = causes_of(ep)
    assert out == ["trapped", None, "reached"]
    counts = cause_counts(jnp.array([CAUSES.index(c) if c else -1 for c in out]))
    assert counts["cause_trapped"] == 1 and counts["cause_reached"] == 1
    assert sum(float(v) for v in counts.values()) == 2


def test_every_real_agent_of_a_rollout_gets_one_cause():
    scenario = make_scenario([[-1.0, 0.0], [1.0, 0.1], [0.0, -1.5]],
                             [[1.0, 0.0], [-1.0, 0.1], [0.0, 1.5]], [[0.0, 0.6]],
                             max_steps=80, perturb=0.05)
    params = env.make_env_params(scenario, num_agents=4)  # one padding agent
    _, metrics = jax.device_get(compiled_policy_rollouts(
        episode_keys(range(3)), params, FixedCBF(jnp.ones(4)), num_steps=80))
    total = sum(metrics[f"cause_{name}"] for name in CAUSES)
    np.testing.assert_array_equal(total, 3.0)
    # Reached agents are "reached" unless they collided on the way.
    home = np.round(3.0 * metrics["success"])
    assert np.all(metrics["cause_reached"] <= home)
    assert np.all(metrics["cause_reached"] + metrics["cause_collided"] >= home)
    np.testing.assert_array_equal(metrics["cause_collided"] > 0,
                                  metrics["deep_collisions"] > 0)
