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
    stats: EpisodeStats [E]; key: PRNG key; update: [] int32 updates done so far.
    """

    net_params: dict
    opt_state: optax.OptState
    env_state: env.EnvState
    stats: EpisodeStats
    key: jax.Array
    update: jax.Array
