"""The per-robot controller: what one real robot runs on what it senses (README, Robot
controller).

* :mod:`~jcbf.robot.observation`: :class:`Observation` (own state, sensed neighbours and
  obstacles), from plain data or JSON, checked with errors that name the field;
* :mod:`~jcbf.robot.padding`: variable counts into fixed slots on the host (nearest kept,
  ``truncated`` reported);
* :mod:`~jcbf.robot.core`: the pure, jittable command of ONE robot from its padded
  observation, built from the batched environment's own functions;
* :mod:`~jcbf.robot.controller`: :class:`RobotController` (``from_run``, ``fixed``,
  ``act``) and :class:`Command`.

``python -m jcbf.robot serve`` (:mod:`jcbf.cli.robot`) runs a controller behind a pipe,
JSON lines in and out; :mod:`jcbf.export` writes it as a ``jax.export`` artifact.

Layering: jcbf.robot sits above jcbf.train (and below jcbf.bench, jcbf.export,
jcbf.paper and jcbf.cli) only so that :meth:`RobotController.from_run` can read a run
folder's checkpoint with :func:`jcbf.runs.load_policy`, the one reader of
that format; it imports it lazily, and everything else here uses jcbf.policies and
jcbf.model only.
"""

from jcbf.robot.controller import (
    DEFAULT_MAX_NEIGHBOURS,
    DEFAULT_MAX_OBSTACLES,
    Command,
    RobotController,
)
from jcbf.robot.core import (
    PaddedObservation,
    RobotOutput,
    agent_views,
    fixed_command,
    local_env,
    local_params,
    online_command,
)
from jcbf.robot.observation import SAME_POSITION, Neighbour, Observation, Obstacle
from jcbf.robot.padding import RANGE_SLACK, Padding, pad_observation

__all__ = [
    "DEFAULT_MAX_NEIGHBOURS", "DEFAULT_MAX_OBSTACLES", "RANGE_SLACK", "SAME_POSITION",
    "Command", "Neighbour", "Observation", "Obstacle", "PaddedObservation", "Padding",
    "RobotController", "RobotOutput", "agent_views", "fixed_command", "local_env",
    "local_params", "online_command", "pad_observation",
]
