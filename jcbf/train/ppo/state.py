"""PPO's rollout buffer (:class:`Transition`), optimiser and initial runner."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jcbf import policies as policy
from jcbf.config import PolicyConfig, PPOConfig
from jcbf.model import env
from jcbf.train.episodes import zero_stats
from jcbf.train.state import RunnerState


@struct.dataclass
class Transition:
    """One environment-step of the rollout buffer (leading axes [T, E] once stacked).

    state: the EnvState the policy saw; graph: its local graph (what the loss needs, so
    that no minibatch pass rebuilds a neighbourhood); z [N, 4] pre-squash action;
    log_prob, value (each agent's critic) [N]; team_value [] (the team critic); reward
    [N] (scaled); active [N] (the agent acted: real and not yet reached); end [N] (the
    agent's return ends after this step: it reached its goal, or the episode ended);
    episode_end [] (the episode ended: every agent reached, or the time cap);
    truncation_value [N], team_truncation_value []: where the episode was cut by the time
    cap before the agent (the team) was done, the critic's value of the state reached,
    else 0 (:func:`jcbf.train.ppo.losses.gae_inputs` bootstraps from it).
    """

    state: env.EnvState
    graph: policy.LocalGraph
    z: jax.Array
    log_prob: jax.Array
    value: jax.Array
    team_value: jax.Array
    reward: jax.Array
    active: jax.Array
    end: jax.Array
    episode_end: jax.Array
    truncation_value: jax.Array
    team_truncation_value: jax.Array


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm),
                       optax.adam(config.learning_rate, eps=1e-5))


def init_runner(key: jax.Array, env_params: env.EnvParams, ppo_config: PPOConfig,
                policy_config: PolicyConfig) -> RunnerState:
    """Fresh policy, optimiser and E freshly reset environments, their clocks staggered.

    Each environment's step counter starts uniformly in [0, max_steps), so its first
    episode is cut short by a random amount. Without this, E environments reset together
    would time out together, and with T much shorter than an episode every update would see
    the same phase of every episode (only starts for many updates, then only time-outs).
    The cut is a truncation, bootstrapped like any other, and the policy has no clock input.
    """
    key_net, key_env, key_clock, key_run = jax.random.split(key, 4)
    del key
    net_params = policy.init(key_net, env_params, policy_config)
    opt_state = make_optimizer(ppo_config).init(net_params)
    env_keys = jax.random.split(key_env, ppo_config.num_envs)
    env_state = jax.vmap(env.reset, in_axes=(0, None))(env_keys, env_params)
    clocks = jax.random.randint(key_clock, (ppo_config.num_envs,), 0, env_params.max_steps,
                                dtype=env_state.t.dtype)
    env_state = env_state.replace(t=clocks)
    return RunnerState(net_params=net_params, opt_state=opt_state, env_state=env_state,
                       stats=zero_stats(ppo_config.num_envs, env_params.num_agents,
                                        whole=False),
                       key=key_run, update=jnp.zeros((), jnp.int32))
