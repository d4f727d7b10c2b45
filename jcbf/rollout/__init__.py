"""Episodes and what is made of them.

* :mod:`~jcbf.rollout.scan`: one episode as one ``lax.scan``; the seed -> key mapping
  every tool shares; the DESIGN-4 record of a trajectory;
* :mod:`~jcbf.rollout.runner`: the one batched runner (seeds x policies in one call);
* :mod:`~jcbf.rollout.metrics`: DESIGN-2 metrics from raw trajectories;
* :mod:`~jcbf.rollout.records`: rollout files (validation, atomic writes);
* :mod:`~jcbf.rollout.safety`: post-hoc classification of collisions;
* :mod:`~jcbf.rollout.geodesic`: the distance to the goal around the obstacles.
"""

from jcbf.rollout.runner import (
    compiled_episodes,
    compiled_fixed_cbf_rollouts,
    compiled_policy_rollouts,
    compiled_random_cbf_rollouts,
    episodes,
    fixed_cbf_rollouts,
    fixed_episodes,
    online_episodes,
    policy_rollouts,
    random_cbf_rollouts,
    random_episodes,
)
from jcbf.rollout.scan import (
    Policy,
    Trajectory,
    compiled_rollout,
    episode_keys,
    random_policy_keys,
    rollout,
    to_record,
    trajectory_metrics,
)

__all__ = [
    "Policy", "Trajectory", "compiled_episodes", "compiled_fixed_cbf_rollouts",
    "compiled_policy_rollouts", "compiled_random_cbf_rollouts", "compiled_rollout",
    "episode_keys", "episodes", "fixed_cbf_rollouts", "fixed_episodes", "online_episodes",
    "policy_rollouts", "random_cbf_rollouts", "random_episodes", "random_policy_keys",
    "rollout", "to_record", "trajectory_metrics",
]
