"""What every trainer carries from update to update: :class:`RunnerState`, checkpointed
whole (PPO's and APG's differ only in their optimiser states)."""

from __future__ import annotations

import jax
import optax
from flax import struct

from jcbf.model import env
from jcbf.train.episodes import EpisodeStats


@struct.dataclass
class RunnerState:
    """Everything one update needs and changes; checkpointed as is.

    net_params, opt_state: policy parameters and Adam state (replicated);
    env_state: EnvState with leading axis [E] (sharded over devices);
    stats: EpisodeStats [E]; key: PRNG key; update: [] int32 updates done so far;
    algo_state: what an algorithm's options carry between updates, name -> array (empty
    by default): PPO's running return statistics (``value_norm``, replicated) and held
    exploration noise (``noise_hold``, [E, N, 4], sharded like env_state).
    """

    net_params: dict
    opt_state: optax.OptState
    env_state: env.EnvState
    stats: EpisodeStats
    key: jax.Array
    update: jax.Array
    algo_state: dict = struct.field(default_factory=dict)


# Top-level parameter groups of jcbf.policies.gnn.ActorCritic that make up the actor; the
# rest (trunk, per-agent and team value heads) is the critic.
ACTOR_KEYS = ("actor", "actor_mean", "log_std", "actor_log_std")
# Entries of RunnerState.algo_state with a leading environment axis.
PER_ENV_ALGO_STATE = ("noise", "history")


def actor_critic_labels(net_params) -> dict:
    """The flax variables {"params": {...}} with every leaf replaced by "actor" or
    "critic" (its group), for ``optax.multi_transform``."""
    return {"params": {k: jax.tree.map(lambda _, k=k: "actor" if k in ACTOR_KEYS
                                       else "critic", v)
                       for k, v in net_params["params"].items()}}
