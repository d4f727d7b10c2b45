"""What the animation (:mod:`jcbf.plot.animate`) and the HTML viewer (:mod:`jcbf.plot.html`)
share: which steps a frame shows, and what each agent's state is at a step.

* :func:`frame_steps`: the steps shown, ``0, K, 2K, ...`` for a stride K, then the last
  step T if the stride does not land on it (so the final state is always shown);
  :func:`default_stride` picks K so that a rollout gives about :data:`DEFAULT_FRAMES`
  frames (a 500-step rollout: K = 9, 57 frames);
* :func:`infeasible` and :func:`overlapping`: per time t = 0..T and agent, whether the
  agent's QP at t was not solved (while it had not reached its goal: the convention of
  :func:`jcbf.plot.plot_rollout` and of the ``infeasible_rate`` metric) and whether its
  disk overlaps another agent's or an obstacle's (distance < sum of radii: what the
  ``collisions`` metric counts).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from jcbf.common.validate import check_int

# About this many frames by default, whatever the rollout's length.
DEFAULT_FRAMES = 60
# The fading trail behind an agent: its last positions, in steps (2 s at dt = 0.05 s).
TRAIL_STEPS = 40


def check_stride(stride) -> int:
    """`stride` as an int >= 1 (InputError naming field ``stride`` otherwise)."""
    return check_int("stride", stride, 1)


def default_stride(num_steps: int) -> int:
    """The stride that shows a `num_steps`-step rollout in about :data:`DEFAULT_FRAMES`
    frames (at least 1)."""
    return max(1, math.ceil(int(num_steps) / DEFAULT_FRAMES))


def frame_steps(num_steps: int, stride: int | None = None) -> np.ndarray:
    """The time steps shown by the frames of a `num_steps`-step rollout (positions at
    t = 0..num_steps): frame k shows step ``k * stride``; when the stride does not land
    on `num_steps`, one more, final frame shows step `num_steps`. `stride` None is
    :func:`default_stride`."""
    stride = default_stride(num_steps) if stride is None else check_stride(stride)
    steps = np.arange(0, int(num_steps) + 1, stride)
    if steps[-1] != num_steps:
        steps = np.append(steps, int(num_steps))
    return steps


def infeasible(record: Mapping[str, np.ndarray]) -> np.ndarray:
    """[T+1, N] bool: agent i's QP at time t was not solved while it had not reached its
    goal (always False at t = T, where no QP is solved)."""
    feasible = np.asarray(record["feasible"], bool)
    reached = np.asarray(record["reached"], bool)
    bad = np.zeros(reached.shape, bool)
    bad[:-1] = ~feasible & ~reached[:-1]
    return bad


def overlapping(record: Mapping[str, np.ndarray]) -> np.ndarray:
    """[T+1, N] bool: agent i's disk overlaps another agent's or an obstacle's at time t
    (centre distance < sum of radii)."""
    positions = np.asarray(record["positions"], float)  # [T+1, N, 2]
    agent_radii = np.asarray(record["agent_radii"], float)
    obstacles = np.asarray(record["obstacles"], float).reshape(-1, 2)
    obstacle_radii = np.asarray(record["obstacle_radii"], float).reshape(-1)
    n = positions.shape[1]
    aa = np.linalg.norm(positions[:, :, None] - positions[:, None], axis=-1)  # [T+1, N, N]
    aa_hit = aa < (agent_radii[:, None] + agent_radii[None, :])[None]
    aa_hit &= ~np.eye(n, dtype=bool)[None]
    ao = np.linalg.norm(positions[:, :, None] - obstacles[None, None], axis=-1)  # [T+1, N, M]
    ao_hit = ao < (agent_radii[:, None] + obstacle_radii[None, :])[None]
    return aa_hit.any(axis=-1) | ao_hit.any(axis=-1)
