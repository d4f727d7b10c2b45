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


def reset_environments(key: jax.Array, env_params: env.EnvParams, num: int) -> env.EnvState:
    """`num` environments reset from ``jax.random.split(key, num)`` -> EnvState [num].

    Run op by op on purpose, while the rest of a fresh runner is one program
    (:func:`fresh_runner_program`): compiled, XLA fuses the perturbation's multiply and
    add into one FMA, which moves a perturbed start by up to an ulp, and every training
    run would then start from other bits than the ones its results were measured from."""
    return jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, num), env_params)


def fresh_runner_program(init):
    """`init(key, env_state, env_params, config, policy_config)` jitted with the two
    configs static: a trainer's fresh runner around its reset environments. One program,
    not op by op: eager, the network's initialisers, the optimiser's state and the clocks
    cost 58 small compiles (PPO, tests' tiny shape: 4.3 s in a fresh process on the
    2-core CPU, against 2.6 s for the one program); compiled, the values are
    the same bit for bit (integer key arithmetic and initialisers alone;
    tests/test_train.py)."""
    return jax.jit(init, static_argnames=("config", "policy_config"))


def actor_critic_labels(net_params) -> dict:
    """The flax variables {"params": {...}} with every leaf replaced by "actor" or
    "critic" (its group), for ``optax.multi_transform``."""
    return {"params": {k: jax.tree.map(lambda _, k=k: "actor" if k in ACTOR_KEYS
                                       else "critic", v)
                       for k, v in net_params["params"].items()}}
