"""The pure pieces of PPO: advantages and losses, with shapes in their docstrings.

The inputs of generalised advantage estimation (:func:`gae_inputs`; the estimator
itself, shared with APG, is :func:`jcbf.train.returns.compute_gae`), the clipped
surrogate and value losses (Schulman et al. 2017) and :func:`ppo_loss`, the objective of
one minibatch. Every mean is over the *active* agent-steps only
(:func:`jcbf.common.arrays.masked_mean`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jcbf import policies as policy
from jcbf.common.arrays import masked_mean
from jcbf.config import PolicyConfig, PPOConfig
from jcbf.train.ppo.anchor import anchor_penalty
from jcbf.train.ppo.state import Transition


def clipped_policy_loss(log_prob, old_log_prob, advantages, mask, clip_eps):
    """PPO's clipped surrogate, negated for minimisation, averaged over `mask`.

    ``-min(r A, clip(r, 1 - eps, 1 + eps) A)`` with ``r = exp(log_prob - old_log_prob)``.
    Returns (loss, approx_kl, clip_frac); approx_kl is the ``(r - 1) - log r`` estimator.
    """
    log_ratio = log_prob - old_log_prob
    ratio = jnp.exp(log_ratio)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    loss = masked_mean(-jnp.minimum(ratio * advantages, clipped * advantages), mask)
    approx_kl = masked_mean((ratio - 1.0) - log_ratio, mask)
    clip_frac = masked_mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32), mask)
    return loss, approx_kl, clip_frac


def clipped_value_loss(value, old_value, returns, mask, clip_eps):
    """``0.5 max((V - R)^2, (V_clip - R)^2)`` averaged over `mask`, where V_clip keeps the
    new value within clip_eps of the value the rollout saw (as in the PPO reference code).
    """
    value_clipped = old_value + jnp.clip(value - old_value, -clip_eps, clip_eps)
    return 0.5 * masked_mean(jnp.maximum((value - returns) ** 2,
                                          (value_clipped - returns) ** 2), mask)


def value_loss(value, old_value, returns, mask, clip_eps, clip: bool = True):
    """The critic's loss: :func:`clipped_value_loss`, or with ``clip=False`` the plain
    ``0.5 (V - R)^2`` averaged over `mask`."""
    if clip:
        return clipped_value_loss(value, old_value, returns, mask, clip_eps)
    return 0.5 * masked_mean((value - returns) ** 2, mask)


def explained_variance(values, returns, mask):
    """``1 - Var(R - V) / Var(R)`` over the masked entries: 1 for a perfect critic, 0 for
    one that predicts the mean, negative for worse; 0 where the returns do not vary."""
    residual = returns - values
    var = lambda x: masked_mean((x - masked_mean(x, mask)) ** 2, mask)
    var_returns = var(returns)
    return jnp.where(var_returns > 0, 1.0 - var(residual) / jnp.maximum(var_returns, 1e-12),
                     0.0)


def normalize_advantages(advantages, mask):
    """Zero mean, unit std over the masked entries (masked-out entries are ignored)."""
    mean = masked_mean(advantages, mask)
    std = jnp.sqrt(masked_mean((advantages - mean) ** 2, mask))
    return (advantages - mean) / (std + 1e-8)


def gae_inputs(transitions: Transition, objective: str, gamma: float):
    """(rewards, values, ends) of the return that ``objective`` maximises, for
    :func:`compute_gae`.

    ``individual``: each agent's scaled reward [T, E, N], its critic's values and the end
    of its return (reaching, or the episode's end). ``team`` (the paper's): the team
    reward ``sum_i r_i`` [T, E] (an agent that has reached adds its reward of 0), the team
    critic's values and the episode's end. Where the time cap truncated a return, the
    critic's value of the state reached is added to that step's reward discounted once,
    ``r + gamma V(s_{t+1})``, so that the cut return is bootstrapped, not treated as ending
    (the values are 0 when bootstrapping is off, :class:`jcbf.config.PPOConfig`).
    """
    if objective == "team":
        rewards = jnp.sum(transitions.reward, axis=-1)
        return (rewards + gamma * transitions.team_truncation_value, transitions.team_value,
                transitions.episode_end)
    return (transitions.reward + gamma * transitions.truncation_value, transitions.value,
            transitions.end)


def ppo_loss(net_params, batch: Transition, advantages, returns, ppo_config: PPOConfig,
             policy_config: PolicyConfig, anchor=None):
    """Clipped PPO objective on a minibatch of environment-steps (leading axis [B]).

    advantages [B, N] (each agent's, or the team's shared by every agent); returns [B, N]
    (``individual``) or [B] (``team``), the targets of the matching critic (standardised
    under ``value_norm``).
    ``policy + vf_coef * value - ent_coef * entropy``; the policy and entropy terms are
    averaged over the active agent-steps, the value term over the agents' (or the
    environments') steps. The network runs on the stored local graphs. With `anchor`
    (mean [B, N, A], log_std [B, N, A], weight []: the selected checkpoint's Gaussian,
    :mod:`jcbf.train.ppo.anchor`) the total adds ``anchor_coef * weight * KL(anchor ||
    pi)``. Returns (total, parts) with parts = {policy_loss, value_loss, entropy,
    approx_kl, clip_frac} and anchor_kl with an anchor.
    """
    out = jax.vmap(policy.apply_graph, in_axes=(None, 0, None))(
        net_params, batch.graph, policy_config)
    mask = batch.active
    log_prob = policy.log_prob_raw(batch.z, out.mean, out.log_std)
    policy_loss, approx_kl, clip_frac = clipped_policy_loss(
        log_prob, batch.log_prob, normalize_advantages(advantages, mask), mask,
        ppo_config.clip_eps)
    if ppo_config.objective == "team":
        critic_loss = value_loss(out.team_value, batch.team_value, returns,
                                 jnp.any(mask, axis=-1), ppo_config.clip_eps,
                                 ppo_config.clip_value)
    else:
        critic_loss = value_loss(out.value, batch.value, returns, mask, ppo_config.clip_eps,
                                 ppo_config.clip_value)
    entropy = masked_mean(policy.entropy(out.log_std), mask)
    total = policy_loss + ppo_config.vf_coef * critic_loss - ppo_config.ent_coef * entropy
    parts = {"policy_loss": policy_loss, "value_loss": critic_loss, "entropy": entropy,
             "approx_kl": approx_kl, "clip_frac": clip_frac}
    if anchor is not None:
        penalty, parts["anchor_kl"] = anchor_penalty(out, anchor, mask,
                                                     ppo_config.anchor_coef)
        total = total + penalty
    return total, parts
