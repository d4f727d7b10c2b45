"""PPO's rollout buffer (:class:`Transition`), optimiser and initial runner."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jcbf import policies as policy
from jcbf.config import PolicyConfig, PPOConfig
from jcbf.model import env, perception
from jcbf.train.episodes import zero_stats
from jcbf.train.ppo import value_norm
from jcbf.train.state import (
    RunnerState,
    actor_critic_labels,
    fresh_runner_program,
    reset_environments,
)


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
    """Adam with global-norm clipping. With ``critic_max_grad_norm`` or
    ``critic_learning_rate`` set, the actor and the critic (:data:`ACTOR_KEYS`) get their
    own clip and learning rate; ``lr_decay_updates`` decays the learning rates linearly to
    0 over that many updates (epochs x minibatches Adam steps each)."""
    def adam(learning_rate: float, max_grad_norm: float):
        if config.lr_decay_updates is not None:
            learning_rate = optax.linear_schedule(
                learning_rate, 0.0,
                config.lr_decay_updates * config.epochs * config.minibatches)
        return optax.chain(optax.clip_by_global_norm(max_grad_norm),
                           optax.adam(learning_rate, eps=1e-5))

    if config.critic_max_grad_norm is None and config.critic_learning_rate is None:
        return adam(config.learning_rate, config.max_grad_norm)
    critic = adam(config.learning_rate if config.critic_learning_rate is None
                  else config.critic_learning_rate,
                  config.max_grad_norm if config.critic_max_grad_norm is None
                  else config.critic_max_grad_norm)
    return optax.multi_transform({"actor": adam(config.learning_rate, config.max_grad_norm),
                                  "critic": critic}, actor_critic_labels)


def init_algo_state(key: jax.Array, env_state: env.EnvState, config: PPOConfig,
                    policy_config: PolicyConfig = PolicyConfig()) -> dict:
    """RunnerState.algo_state of PPO's options: running return statistics
    (:mod:`jcbf.train.ppo.value_norm`), the first held noise draws [E, N, A], and under
    ``config.perception`` each environment's history of true states (a
    :class:`jcbf.model.perception.History` [E, D + 1, N, 2])."""
    algo_state = {}
    if config.value_norm:
        algo_state.update(value_norm.init())
    if config.noise_hold > 1:
        algo_state["noise"] = jax.random.normal(
            key, env_state.positions.shape[:2] + (policy.action_size(policy_config),))
    if config.perception:
        # The last true states each environment's perception levels may read (delays).
        algo_state["history"] = jax.vmap(
            lambda p, v: perception.init_history(p, v, perception_history(config) - 1))(
                env_state.positions, env_state.velocities)
    return algo_state


def anchor_enabled(config: PPOConfig) -> bool:
    """Whether the run keeps an anchor (``anchor_coef`` or ``rollback_margin`` set;
    :mod:`jcbf.train.ppo.anchor`)."""
    return config.anchor_coef > 0 or config.rollback_margin is not None


def init_anchor(net_params) -> dict:
    """The anchor's algo_state entries of a fresh run (:mod:`jcbf.train.ppo.anchor`): the
    initial network as a placeholder anchor, weight 0 (no checkpoint selected yet), no
    rollback pending."""
    return {"anchor": net_params, "anchor_weight": jnp.zeros((), jnp.float32),
            "rollback": jnp.zeros((), jnp.float32)}


def perception_history(config: PPOConfig) -> int:
    """How many past true states training under perception keeps: the largest delay
    of ``config.perception`` + 1."""
    return max(level.delay for level in config.perception) + 1


def init_runner(key: jax.Array, env_params: env.EnvParams, ppo_config: PPOConfig,
                policy_config: PolicyConfig) -> RunnerState:
    """Fresh policy, optimiser and E freshly reset environments, their clocks staggered.

    Each environment's step counter starts uniformly in [0, max_steps), so its first
    episode is cut short by a random amount. Without this, E environments reset together
    would time out together, and with T much shorter than an episode every update would see
    the same phase of every episode (only starts for many updates, then only time-outs).
    The cut is a truncation, bootstrapped like any other, and the policy has no clock input.
    With ``ppo_config.sync_clocks`` every clock starts at 0 instead (lock-step episodes).
    """
    _, key_env, _, _ = jax.random.split(key, 4)
    env_state = reset_environments(key_env, env_params, ppo_config.num_envs)
    return _fresh_runner(key, env_state, env_params, ppo_config, policy_config)


def _init(key, env_state, env_params, config: PPOConfig, policy_config: PolicyConfig):
    """init_runner around its reset environments (one program, :data:`_fresh_runner`)."""
    key_net, _, key_clock, key_run = jax.random.split(key, 4)
    # Its own stream (not a fifth split), so that runs without the options start as before.
    key_noise = jax.random.fold_in(key, 1)
    net_params = policy.init(key_net, env_params, policy_config)
    opt_state = make_optimizer(config).init(net_params)
    clocks = jax.random.randint(key_clock, (config.num_envs,), 0, env_params.max_steps,
                                dtype=env_state.t.dtype)
    if not config.sync_clocks:  # the draw is made either way: the same key stream
        env_state = env_state.replace(t=clocks)
    algo_state = init_algo_state(key_noise, env_state, config, policy_config)
    if anchor_enabled(config):
        algo_state.update(init_anchor(net_params))
    return RunnerState(net_params=net_params, opt_state=opt_state, env_state=env_state,
                       # A lock-step first episode starts at step 0: whole, logged.
                       stats=zero_stats(config.num_envs, env_params.num_agents,
                                        whole=config.sync_clocks),
                       key=key_run, update=jnp.zeros((), jnp.int32),
                       algo_state=algo_state)


_fresh_runner = fresh_runner_program(_init)
