"""Experience collection: ``num_steps`` steps of E environments with auto-reset.

The policy samples z, the environment steps with ``to_cbf_params(z)``, and an
environment whose episode ended restarts from a fresh perturbed layout inside the scan.
Samples are agent-steps. An agent that has reached its goal stands still with reward 0
(DESIGN 1); its later steps carry no decision, so they are masked out of the loss, and
reaching is a terminal state for that agent's return. The end of an episode (all agents
reached, or ``max_steps``) is terminal for every agent. Padding agents never count."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jcbf import policies as policy
from jcbf.config import PolicyConfig, PPOConfig
from jcbf.model import env, perception
from jcbf.rollout.step import policy_graph, policy_step
from jcbf.train.episodes import restart_done, track_episodes
from jcbf.train.ppo import value_norm
from jcbf.train.ppo.state import Transition, perception_history
from jcbf.train.state import RunnerState


@struct.dataclass
class NoiseSampler:
    """The GNN sampling its actions from given normal draws: a graph policy of
    :func:`jcbf.rollout.step.policy_step` whose ``decide(noise, graph)`` takes the step's
    standard normal draws noise [N, A] (``z = mean + std * noise``, what
    :func:`jcbf.policies.sample` computes from a key), so that E environments can share
    one key's [E, N, A] draws."""

    net_params: Any
    config: PolicyConfig = struct.field(pytree_node=False, default=PolicyConfig())

    @property
    def graph_config(self) -> PolicyConfig:
        return self.config

    @property
    def output_fields(self) -> tuple:
        return policy.output_fields(self.config)

    def decide(self, noise: jax.Array, graph) -> policy.GNNDecision:
        out = policy.apply_graph(self.net_params, graph, self.config)
        return policy.decide_from_z(out, out.mean + jnp.exp(out.log_std) * noise,
                                    self.config)


def collect(runner: RunnerState, env_params: env.EnvParams, ppo_config: PPOConfig,
            policy_config: PolicyConfig):
    """num_steps steps of E environments with auto-reset.

    Reaching its goal ends an agent's return, and every agent reaching ends the team's;
    the time cap only *truncates* the episode: with ``ppo_config.bootstrap_truncation``
    the critic values the state the last step reached (before the reset replaces it) and
    the return is bootstrapped from that value, otherwise it is cut there.
    With ``noise_hold`` k > 1 each environment's draws are redrawn only when its clock is
    a multiple of k (the held draws travel in ``runner.algo_state["noise"]``); the stored
    ``z`` and ``log_prob`` are those of the applied action, so PPO's ratio is of what was
    applied. Transition values are the critic's outputs (standardised under
    ``value_norm``); truncation values are returns (de-standardised).
    Under ``ppo_config.perception`` environment e senses at level e % L: the policy (its
    stored graph, so the loss too) reads each agent's sensed view, drawn from the
    environment's history of true states (``runner.algo_state["history"]``, restarted
    with the episode); the dynamics, rewards and the truncation bootstrap's critic read
    the true state (a critic may be centralised: it only shapes advantages).
    Returns (runner, Transition [T, E], episode summaries [T, E] dict).
    """
    sampler = NoiseSampler(runner.net_params, policy_config)
    # One environment's step, vmapped: the tables once, the policy on them, env.step.
    step = jax.vmap(lambda noise, s, sensed: policy_step(noise, s, env_params, sampler,
                                                         sensed))
    sensing = bool(ppo_config.perception)
    if sensing:
        num_envs = runner.env_state.positions.shape[0]
        levels = perception.stack_levels(ppo_config.perception)
        levels = jax.tree.map(
            lambda x: x[jnp.arange(num_envs) % len(ppo_config.perception)], levels)
        sense = jax.vmap(perception.perceive)
        delay = perception_history(ppo_config) - 1
        restart_history = jax.vmap(lambda p, v: perception.init_history(p, v, delay))
    value_of = jax.vmap(lambda s: policy.apply_graph(
        runner.net_params, policy_graph(s, env_params, policy_config), policy_config))
    agent_mask = env_params.agent_mask
    hold = ppo_config.noise_hold
    # The critic's outputs as returns (de-standardised under value_norm).
    as_return = ((lambda v: value_norm.denormalize(runner.algo_state, v))
                 if ppo_config.value_norm else (lambda v: v))

    def one_step(carry, _):
        state, stats, key, held, history = carry
        sensed = None
        if sensing:  # a split of its own, so that runs without perception are unchanged
            key, key_sense = jax.random.split(key)
            sensed = sense(jax.random.split(key_sense, state.positions.shape[0]), history,
                           state.obstacles, levels)
        key, key_action, key_reset = jax.random.split(key, 3)
        # The E x N x A normal draws of the sampled actions, from one key.
        noise = jax.random.normal(key_action, state.positions.shape[:2]
                                  + (policy.action_size(policy_config),))
        if hold > 1:  # redrawn every `hold` steps of each environment's clock
            noise = jnp.where((state.t % hold == 0)[:, None, None], noise, held)
            held = noise
        result = step(noise, state, sensed)
        next_state, reward, done, info = result.state, result.reward, result.done, result.info
        graph, decision = result.graph, result.decision
        out, z, log_prob = decision.output, decision.z, decision.log_prob

        active = ~state.reached & agent_mask
        end = next_state.reached | done[:, None]
        # Cut by the time cap before it was done: the agent (the team) had not reached.
        truncated = done[:, None] & ~next_state.reached
        team_truncated = done & ~jnp.all(next_state.reached, axis=-1)
        if ppo_config.bootstrap_truncation:
            reached_out = value_of(next_state)
            truncation_value = jnp.where(truncated, as_return(reached_out.value), 0.0)
            team_truncation_value = jnp.where(team_truncated,
                                              as_return(reached_out.team_value), 0.0)
        else:
            truncation_value = jnp.zeros_like(out.value)
            team_truncation_value = jnp.zeros_like(out.team_value)

        stats, episode = track_episodes(stats, state, next_state, reward, done, info,
                                        env_params)
        next_state, stats = restart_done(key_reset, next_state, stats, done, env_params)
        if sensing:  # the newest true state in; a restarted episode starts a new history
            pushed = jax.vmap(perception.push_history)(history, next_state.positions,
                                                       next_state.velocities)
            fresh = restart_history(next_state.positions, next_state.velocities)
            history = jax.tree.map(
                lambda new, old: jnp.where(done.reshape((-1,) + (1,) * (new.ndim - 1)),
                                           new, old), fresh, pushed)

        transition = Transition(
            state=state, graph=graph, z=z, log_prob=log_prob, value=out.value,
            team_value=out.team_value, reward=reward * ppo_config.reward_scale,
            active=active, end=end, episode_end=done, truncation_value=truncation_value,
            team_truncation_value=team_truncation_value)
        return (next_state, stats, key, held, history), (transition, episode)

    carry = (runner.env_state, runner.stats, runner.key, runner.algo_state.get("noise"),
             runner.algo_state.get("history"))
    (env_state, stats, key, held, history), (transitions, episodes) = jax.lax.scan(
        one_step, carry, None, length=ppo_config.num_steps)
    runner = runner.replace(env_state=env_state, stats=stats, key=key)
    if hold > 1:
        runner = runner.replace(algo_state={**runner.algo_state, "noise": held})
    if sensing:
        runner = runner.replace(algo_state={**runner.algo_state, "history": history})
    return runner, transitions, episodes


def warm_up(runner: RunnerState, env_params: env.EnvParams, ppo_config: PPOConfig,
            policy_config: PolicyConfig) -> RunnerState:
    """``runner`` after ceil(max_steps / num_steps) rollouts of the current policy whose
    transitions are discarded (PPOConfig.warmup): with the staggered clocks of
    :func:`jcbf.train.ppo.state.init_runner` every environment has then been cut (or
    finished) and restarted once, and is at a phase of its episode spread over the whole
    episode, instead of every environment starting at its reset layout. Nothing is
    learned: net_params, the optimiser and the update count are unchanged. With
    ``ppo_config.sync_clocks`` there is nothing to spread: the environments stay in
    lock-step, all at the same phase. One compiled rollout, called in a host loop at
    initialisation only."""
    chunk = jax.jit(lambda r, p: collect(r, p, ppo_config, policy_config)[0])
    for _ in range(-(-int(env_params.max_steps) // ppo_config.num_steps)):
        runner = chunk(runner, env_params)
    return runner
