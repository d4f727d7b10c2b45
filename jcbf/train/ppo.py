"""PPO for the CBF-tuning policy: one compiled ``update`` (rollout, GAE, clipped PPO, Adam).

In the spirit of PureJaxRL the whole training step is one jitted function of a named
pytree, :class:`RunnerState`:

1. **rollout** -- ``lax.scan`` over ``num_steps`` steps of ``num_envs`` environments
   (``vmap`` of :func:`jcbf.model.env.step`), sampling CBF parameters from the GNN policy, with
   auto-reset: an environment whose episode ended starts a fresh perturbed episode;
2. **GAE** per agent (:func:`compute_gae`), with the per-agent critic of
   :mod:`jcbf.policies`;
3. ``epochs`` x ``minibatches`` of the clipped PPO loss (:func:`ppo_loss`) with value
   and entropy terms, optimised by optax Adam with global-norm gradient clipping.

Samples are agent-steps. An agent that has reached its goal stands still with reward 0
(DESIGN 1); its later steps carry no decision, so they are masked out of the loss, and
reaching is a terminal state for that agent's return. The end of an episode (all agents
reached, or ``max_steps``) is terminal for every agent. Padding agents never count.

The environment axis is sharded over ``jax.devices()`` (:func:`shard_runner`); the same
program runs unchanged on one device.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jcbf import policies as policy
from jcbf.model import env
from jcbf.policies import PolicyConfig


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters. Frozen and hashable: static under jit.

    The CPU defaults (64 environments x 128 steps = 8,192 environment-steps, 32,768
    agent-steps with 4 agents, per update) train ``poc`` in minutes on 2 cores; on a GPU
    use ``num_envs >= 4096``.
    """

    num_envs: int = 64
    num_steps: int = 128  # rollout length per update, per environment
    epochs: int = 4
    minibatches: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    learning_rate: float = 3e-4
    max_grad_norm: float = 0.5
    # Rewards are multiplied by this for learning only (logged returns are raw): it keeps
    # value targets O(1), so the critic's gradients do not dominate the clipped global norm.
    reward_scale: float = 0.1

    def __post_init__(self):
        for name in ("num_envs", "num_steps", "epochs", "minibatches"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if (self.num_envs * self.num_steps) % self.minibatches:
            raise ValueError(
                f"minibatches ({self.minibatches}) must divide num_envs * num_steps "
                f"({self.num_envs * self.num_steps})")
        for name, lo, hi in (("gamma", 0.0, 1.0), ("gae_lambda", 0.0, 1.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")
        for name in ("clip_eps", "learning_rate", "max_grad_norm", "reward_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        for name in ("vf_coef", "ent_coef"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {value}")


@struct.dataclass
class EpisodeStats:
    """Running sums of the current episode of each environment (leading axis E).

    team_return [] (raw team reward), path_length [N] (m, up to reaching).
    """

    team_return: jax.Array
    path_length: jax.Array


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


@struct.dataclass
class Transition:
    """One environment-step of the rollout buffer (leading axes [T, E] once stacked).

    state: the EnvState the policy saw; z [N, 4] pre-squash action; log_prob, value,
    reward (scaled), active (the agent acted: real and not yet reached), terminal (the
    agent's return ends after this step) [N].
    """

    state: env.EnvState
    z: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    active: jax.Array
    terminal: jax.Array


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm),
                       optax.adam(config.learning_rate, eps=1e-5))


def _zero_stats(num_envs: int, num_agents: int) -> EpisodeStats:
    return EpisodeStats(team_return=jnp.zeros((num_envs,)),
                        path_length=jnp.zeros((num_envs, num_agents)))


def init_runner(key: jax.Array, env_params: env.EnvParams, ppo_config: PPOConfig,
                policy_config: PolicyConfig) -> RunnerState:
    """Fresh policy, optimiser and E freshly reset environments."""
    key_net, key_env, key_run = jax.random.split(key, 3)
    del key
    net_params = policy.init(key_net, env_params, policy_config)
    opt_state = make_optimizer(ppo_config).init(net_params)
    env_keys = jax.random.split(key_env, ppo_config.num_envs)
    env_state = jax.vmap(env.reset, in_axes=(0, None))(env_keys, env_params)
    return RunnerState(net_params=net_params, opt_state=opt_state, env_state=env_state,
                       stats=_zero_stats(ppo_config.num_envs, env_params.num_agents),
                       key=key_run, update=jnp.zeros((), jnp.int32))


def compute_gae(rewards: jax.Array, values: jax.Array, terminals: jax.Array,
                last_values: jax.Array, gamma: float, gae_lambda: float):
    """Generalised advantage estimates, scanning backwards over time (axis 0).

    rewards, values, terminals: [T, ...]; last_values: [...] (value of the state after
    the last step). ``terminals[t]`` = the return ends after step t: no bootstrap from
    ``values[t + 1]`` (which then belongs to a new episode).
    Returns (advantages, returns), both [T, ...], returns = advantages + values.
    """
    not_end = 1.0 - terminals.astype(values.dtype)

    def backwards(carry, x):
        next_advantage, next_value = carry
        reward, value, cont = x
        delta = reward + gamma * next_value * cont - value
        advantage = delta + gamma * gae_lambda * cont * next_advantage
        return (advantage, value), advantage

    init = (jnp.zeros_like(last_values), last_values)
    _, advantages = jax.lax.scan(backwards, init, (rewards, values, not_end), reverse=True)
    return advantages, advantages + values


def _masked_mean(x, mask):
    mask = mask.astype(x.dtype)
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def clipped_policy_loss(log_prob, old_log_prob, advantages, mask, clip_eps):
    """PPO's clipped surrogate, negated for minimisation, averaged over `mask`.

    ``-min(r A, clip(r, 1 - eps, 1 + eps) A)`` with ``r = exp(log_prob - old_log_prob)``.
    Returns (loss, approx_kl, clip_frac); approx_kl is the ``(r - 1) - log r`` estimator.
    """
    log_ratio = log_prob - old_log_prob
    ratio = jnp.exp(log_ratio)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    loss = _masked_mean(-jnp.minimum(ratio * advantages, clipped * advantages), mask)
    approx_kl = _masked_mean((ratio - 1.0) - log_ratio, mask)
    clip_frac = _masked_mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32), mask)
    return loss, approx_kl, clip_frac


def clipped_value_loss(value, old_value, returns, mask, clip_eps):
    """``0.5 max((V - R)^2, (V_clip - R)^2)`` averaged over `mask`, where V_clip keeps the
    new value within clip_eps of the value the rollout saw (as in the PPO reference code).
    """
    value_clipped = old_value + jnp.clip(value - old_value, -clip_eps, clip_eps)
    return 0.5 * _masked_mean(jnp.maximum((value - returns) ** 2,
                                          (value_clipped - returns) ** 2), mask)


def normalize_advantages(advantages, mask):
    """Zero mean, unit std over the masked entries (masked-out entries are ignored)."""
    mean = _masked_mean(advantages, mask)
    std = jnp.sqrt(_masked_mean((advantages - mean) ** 2, mask))
    return (advantages - mean) / (std + 1e-8)


def ppo_loss(net_params, batch: Transition, advantages, returns, env_params: env.EnvParams,
             ppo_config: PPOConfig, policy_config: PolicyConfig):
    """Clipped PPO objective on a minibatch of environment-steps (leading axis [B]).

    ``policy + vf_coef * value - ent_coef * entropy``, every term averaged over the active
    agent-steps only. Returns (total, parts) with parts = {policy_loss, value_loss,
    entropy, approx_kl, clip_frac}.
    """
    out = jax.vmap(policy.apply, in_axes=(None, 0, None, None))(
        net_params, batch.state, env_params, policy_config)
    mask = batch.active
    log_prob = policy.log_prob_raw(batch.z, out.mean, out.log_std)
    policy_loss, approx_kl, clip_frac = clipped_policy_loss(
        log_prob, batch.log_prob, normalize_advantages(advantages, mask), mask,
        ppo_config.clip_eps)
    value_loss = clipped_value_loss(out.value, batch.value, returns, mask,
                                    ppo_config.clip_eps)
    entropy = _masked_mean(policy.entropy(out.log_std), mask)
    total = policy_loss + ppo_config.vf_coef * value_loss - ppo_config.ent_coef * entropy
    parts = {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy,
             "approx_kl": approx_kl, "clip_frac": clip_frac}
    return total, parts


def _rollout(runner: RunnerState, env_params: env.EnvParams, ppo_config: PPOConfig,
             policy_config: PolicyConfig):
    """num_steps steps of E environments with auto-reset.

    Returns (runner, Transition [T, E], episode summaries [T, E] dict).
    """
    apply = jax.vmap(policy.apply, in_axes=(None, 0, None, None))
    step = jax.vmap(env.step, in_axes=(0, 0, None))
    reset = jax.vmap(env.reset, in_axes=(0, None))
    agent_mask = env_params.agent_mask

    def one_step(carry, _):
        state, stats, key = carry
        key, key_action, key_reset = jax.random.split(key, 3)
        out = apply(runner.net_params, state, env_params, policy_config)
        z = policy.sample(key_action, out.mean, out.log_std)
        log_prob = policy.log_prob_raw(z, out.mean, out.log_std)
        next_state, reward, done, info = step(state, policy.to_cbf_params(z), env_params)

        active = ~state.reached & agent_mask
        terminal = next_state.reached | done[:, None]
        speed = jnp.linalg.norm(info["controls"], axis=-1)
        stats = EpisodeStats(
            team_return=stats.team_return + jnp.sum(reward, axis=-1),
            path_length=stats.path_length + jnp.where(active, speed * env_params.dt, 0.0))
        start_dist = jnp.linalg.norm(next_state.goals - next_state.starts, axis=-1)
        spl_agent = jnp.where(next_state.reached,
                              start_dist / jnp.maximum(jnp.maximum(start_dist,
                                                                   stats.path_length), 1e-9),
                              0.0)
        num_real = jnp.maximum(jnp.sum(agent_mask), 1)
        episode = {
            "done": done,
            "return": stats.team_return,
            "success": jnp.sum(next_state.reached & agent_mask, axis=-1) / num_real,
            "episode_success": jnp.all(next_state.reached, axis=-1),
            "spl": jnp.sum(jnp.where(agent_mask, spl_agent, 0.0), axis=-1) / num_real,
            "length": next_state.t,
            "infeasible": jnp.sum(active & ~info["feasible"], axis=-1),
            "collided": jnp.sum(active & info["collided"], axis=-1),
            "active": jnp.sum(active, axis=-1),
            "reward": jnp.sum(reward, axis=-1),
        }

        fresh = reset(jax.random.split(key_reset, done.shape[0]), env_params)
        restart = lambda new, old: jnp.where(
            done.reshape(done.shape + (1,) * (old.ndim - 1)), new, old)
        next_state = jax.tree.map(restart, fresh, next_state)
        stats = jax.tree.map(restart, _zero_stats(*stats.path_length.shape), stats)

        transition = Transition(
            state=state, z=z, log_prob=log_prob, value=out.value,
            reward=reward * ppo_config.reward_scale, active=active, terminal=terminal)
        return (next_state, stats, key), (transition, episode)

    carry = (runner.env_state, runner.stats, runner.key)
    (env_state, stats, key), (transitions, episodes) = jax.lax.scan(
        one_step, carry, None, length=ppo_config.num_steps)
    runner = runner.replace(env_state=env_state, stats=stats, key=key)
    return runner, transitions, episodes


def _episode_summary(episodes: dict) -> dict:
    """Means over the episodes that ended during the rollout (NaN when none did)."""
    done = episodes["done"]
    count = jnp.sum(done)
    mean_done = lambda x: jnp.where(count > 0, jnp.sum(jnp.where(done, x, 0.0)) / count,
                                    jnp.nan)
    return {
        "episodes": count,
        "episode_return": mean_done(episodes["return"]),
        "success": mean_done(episodes["success"]),
        "episode_success": mean_done(episodes["episode_success"].astype(jnp.float32)),
        "spl": mean_done(episodes["spl"]),
        "episode_length": mean_done(episodes["length"].astype(jnp.float32)),
        "infeasible_rate": jnp.sum(episodes["infeasible"])
        / jnp.maximum(jnp.sum(episodes["active"]), 1),
        "collision_rate": jnp.sum(episodes["collided"])
        / jnp.maximum(jnp.sum(episodes["active"]), 1),
        "reward_per_step": jnp.mean(episodes["reward"]),
    }


def update(runner: RunnerState, env_params: env.EnvParams, ppo_config: PPOConfig,
           policy_config: PolicyConfig):
    """One PPO update: rollout, GAE, epochs x minibatches of clipped PPO + Adam.

    Returns (runner, metrics) with metrics a dict of scalars (see _episode_summary and
    ppo_loss's parts, averaged over the minibatches of the last epoch).
    Jit with ppo_config and policy_config static (:data:`compiled_update`).
    """
    runner, transitions, episodes = _rollout(runner, env_params, ppo_config, policy_config)
    last = jax.vmap(policy.apply, in_axes=(None, 0, None, None))(
        runner.net_params, runner.env_state, env_params, policy_config)
    advantages, returns = compute_gae(transitions.reward, transitions.value,
                                      transitions.terminal, last.value, ppo_config.gamma,
                                      ppo_config.gae_lambda)

    batch_size = ppo_config.num_envs * ppo_config.num_steps
    flat = lambda x: x.reshape((batch_size,) + x.shape[2:])
    data = jax.tree.map(flat, (transitions, advantages, returns))
    optimizer = make_optimizer(ppo_config)
    grad_fn = jax.value_and_grad(ppo_loss, has_aux=True)

    def minibatch_step(carry, minibatch):
        net_params, opt_state = carry
        batch, adv, ret = minibatch
        (_, parts), grads = grad_fn(net_params, batch, adv, ret, env_params, ppo_config,
                                    policy_config)
        updates, opt_state = optimizer.update(grads, opt_state, net_params)
        net_params = optax.apply_updates(net_params, updates)
        parts["grad_norm"] = optax.tree.norm(grads)
        return (net_params, opt_state), parts

    def epoch(carry, key):
        order = jax.random.permutation(key, batch_size)
        shuffled = jax.tree.map(
            lambda x: x[order].reshape((ppo_config.minibatches, -1) + x.shape[1:]), data)
        return jax.lax.scan(minibatch_step, carry, shuffled)

    key, key_epochs = jax.random.split(runner.key)
    (net_params, opt_state), parts = jax.lax.scan(
        epoch, (runner.net_params, runner.opt_state),
        jax.random.split(key_epochs, ppo_config.epochs))
    runner = runner.replace(net_params=net_params, opt_state=opt_state, key=key,
                            update=runner.update + 1)
    metrics = _episode_summary(episodes)
    metrics.update({k: jnp.mean(v[-1]) for k, v in parts.items()})
    metrics["value_mean"] = _masked_mean(transitions.value, transitions.active)
    return runner, metrics


# Not donating the runner: a checkpoint of it may still be in flight when the next
# update starts.
compiled_update = jax.jit(update, static_argnames=("ppo_config", "policy_config"))

_EXECUTABLES: dict = {}


def compile_update(runner: RunnerState, env_params: env.EnvParams, ppo_config: PPOConfig,
                   policy_config: PolicyConfig):
    """(executable, compile seconds) of the update for these shapes, shardings and configs.

    Ahead-of-time compiled, so a call with anything else (a changed dtype, a weak type,
    another sharding) is an error rather than a silent retrace. Executables are cached
    per process: a resumed run in the same process (tests) does not compile again.
    """
    spec = lambda tree: (jax.tree.structure(tree), tuple(
        (x.shape, x.dtype, getattr(x, "weak_type", False), getattr(x, "sharding", None))
        for x in jax.tree.leaves(tree)))
    cache_key = (spec(runner), spec(env_params), ppo_config, policy_config)
    if cache_key in _EXECUTABLES:
        return _EXECUTABLES[cache_key], 0.0
    t0 = time.perf_counter()
    executable = compiled_update.lower(runner, env_params, ppo_config, policy_config).compile()
    _EXECUTABLES[cache_key] = executable
    return executable, time.perf_counter() - t0


# ---------------------------------------------------------------------------------------
# Devices


def env_mesh(devices=None) -> Mesh:
    """A 1-D mesh named "env" over the given (default: all) devices."""
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("env",))


def _place(tree, sharding):
    """Host copies of `tree`'s leaves laid out by `sharding`, built shard by shard from
    the (identical) host value, so it also works when the mesh spans several processes."""
    def one(x):
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree.map(one, tree)


def shard_runner(runner: RunnerState, mesh: Mesh) -> RunnerState:
    """Place the environment axis of env_state/stats across the mesh; replicate the rest.

    num_envs must be divisible by the number of devices.
    """
    split = NamedSharding(mesh, PartitionSpec("env"))
    replicated = NamedSharding(mesh, PartitionSpec())
    return runner.replace(
        net_params=_place(runner.net_params, replicated),
        opt_state=_place(runner.opt_state, replicated),
        env_state=_place(runner.env_state, split),
        stats=_place(runner.stats, split),
        key=_place(runner.key, replicated),
        update=_place(runner.update, replicated),
    )
