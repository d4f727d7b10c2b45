"""PPO for the CBF-tuning policy: one compiled ``update`` (collect, GAE, clipped PPO, Adam).

In the spirit of PureJaxRL the whole training step is one jitted function of a named
pytree, :class:`~jcbf.train.state.RunnerState`:

1. **collect** (:func:`jcbf.train.ppo.collect.collect`) -- ``lax.scan`` over ``num_steps``
   steps of ``num_envs`` environments (``vmap`` of :func:`jcbf.model.env.step`),
   sampling CBF parameters from the GNN policy, with auto-reset;
2. **GAE** of the return that ``ppo_config.objective`` maximises
   (:func:`jcbf.train.ppo.losses.gae_inputs`, :func:`jcbf.train.returns.compute_gae`): each
   agent's with its own critic, or the team's with the team critic of
   :mod:`jcbf.policies.gnn`, bootstrapped where the time cap truncated it;
3. ``epochs`` x ``minibatches`` of the clipped PPO loss (:func:`jcbf.train.ppo.losses.ppo_loss`)
   with value and entropy terms, optimised by optax Adam with global-norm clipping.

The options of issue 24 (:class:`~jcbf.config.PPOConfig`) enter here: running return
statistics for the critic's targets (``value_norm``, :mod:`jcbf.train.ppo.value_norm`),
the unclipped value loss, separate actor and critic clips and learning rates, a learning
rate decay, the KL guard (``target_kl``), held exploration noise (in collect),
annealed exploration (``std_decay_updates``, :func:`cap_log_std`) and the trust region
around the selected checkpoint (``anchor_coef``, :mod:`jcbf.train.ppo.anchor`). Every
update logs the explained variance of the critic, the KL and the clip fraction.

The environment axis is sharded over ``jax.devices()`` (:mod:`jcbf.train.sharding`); the
same program runs unchanged on one device."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from jcbf import policies as policy
from jcbf.common.arrays import masked_mean
from jcbf.config import PolicyConfig, PPOConfig
from jcbf.model import env
from jcbf.rollout.step import policy_graph
from jcbf.train.compile import compile_cached
from jcbf.train.episodes import episode_summary
from jcbf.train.ppo import value_norm
from jcbf.train.ppo.anchor import anchor_outputs
from jcbf.train.ppo.collect import collect
from jcbf.train.ppo.losses import explained_variance, gae_inputs, ppo_loss
from jcbf.train.ppo.state import make_optimizer
from jcbf.train.returns import compute_gae
from jcbf.train.state import RunnerState


def update(runner: RunnerState, env_params: env.EnvParams, ppo_config: PPOConfig,
           policy_config: PolicyConfig):
    """One PPO update: rollout, GAE, epochs x minibatches of clipped PPO + Adam.

    Returns (runner, metrics) with metrics a dict of scalars (see
    :func:`~jcbf.train.episodes.episode_summary` and ppo_loss's parts, averaged over the
    minibatches of the last epoch).
    Jit with ppo_config and policy_config static (:data:`compiled_update`).
    """
    stats_before = runner.algo_state  # the statistics the rollout was collected under
    runner, transitions, episodes = collect(runner, env_params, ppo_config, policy_config)
    # The critic's value of the state the rollout reached, on that state's own tables
    # when the environment is capped (what the policy and the QP of that state see).
    last = jax.vmap(lambda s: policy.apply_graph(
        runner.net_params, policy_graph(s, env_params, policy_config), policy_config))(
        runner.env_state)
    team = ppo_config.objective == "team"
    as_return = ((lambda v: value_norm.denormalize(stats_before, v))
                 if ppo_config.value_norm else (lambda v: v))
    rewards, values, ends = gae_inputs(transitions, ppo_config.objective, ppo_config.gamma)
    values = as_return(values)
    advantages, returns = compute_gae(rewards, values, ends,
                                      as_return(last.team_value if team else last.value),
                                      ppo_config.gamma, ppo_config.gae_lambda)
    # Where the critic is scored: every environment-step (team), every active agent-step.
    value_mask = (jnp.any(transitions.active, axis=-1) if team else transitions.active)
    explained = explained_variance(values, returns, value_mask)
    targets = returns
    if ppo_config.value_norm:
        stats = value_norm.update(stats_before, returns, value_mask)
        runner = runner.replace(algo_state={**runner.algo_state, **stats})
        targets = value_norm.normalize(stats, returns)
    if team:  # the team's advantage is every agent's: [T, E] -> [T, E, N]
        advantages = jnp.broadcast_to(advantages[..., None], transitions.active.shape)

    batch_size = ppo_config.num_envs * ppo_config.num_steps
    flat = lambda x: x.reshape((batch_size,) + x.shape[2:])
    # The loss reads the stored graphs; the states stay out of the shuffled minibatches.
    data = jax.tree.map(flat, (transitions.replace(state=None), advantages, targets))
    # The trust region around the selected checkpoint (jcbf.train.ppo.anchor): the
    # anchor's Gaussian on every stored graph, computed once, shuffled with the batch.
    if ppo_config.anchor_coef > 0:
        data = data + (anchor_outputs(runner, data[0].graph, policy_config),)
    anchor_weight = runner.algo_state.get("anchor_weight")
    optimizer = make_optimizer(ppo_config)
    grad_fn = jax.value_and_grad(ppo_loss, has_aux=True)
    # KL guard: skip the rest of the update once a minibatch has moved this far.
    kl_limit = None if ppo_config.target_kl is None else 1.5 * ppo_config.target_kl

    def minibatch_step(carry, minibatch):
        net_params, opt_state, stopped = carry
        batch, adv, ret = minibatch[:3]
        anchor = None if len(minibatch) == 3 else (*minibatch[3], anchor_weight)
        (_, parts), grads = grad_fn(net_params, batch, adv, ret, ppo_config, policy_config,
                                    anchor)
        updates, new_opt_state = optimizer.update(grads, opt_state, net_params)
        new_params = optax.apply_updates(net_params, updates)
        parts["grad_norm"] = optax.tree.norm(grads)
        if kl_limit is not None:
            stopped = stopped | (parts["approx_kl"] > kl_limit)
            keep = lambda old, new: jax.tree.map(
                lambda o, n: jnp.where(stopped, o, n), old, new)
            new_params, new_opt_state = keep(net_params, new_params), keep(opt_state,
                                                                           new_opt_state)
        parts["steps_taken"] = (~stopped).astype(jnp.float32)
        return (new_params, new_opt_state, stopped), parts

    def epoch(carry, key):
        order = jax.random.permutation(key, batch_size)
        # Explicit sizes, not -1: a layout without obstacles has empty graph arrays.
        shuffled = jax.tree.map(
            lambda x: x[order].reshape((ppo_config.minibatches,
                                        batch_size // ppo_config.minibatches)
                                       + x.shape[1:]), data)
        return jax.lax.scan(minibatch_step, carry, shuffled)

    key, key_epochs = jax.random.split(runner.key)
    (net_params, opt_state, _), parts = jax.lax.scan(
        epoch, (runner.net_params, runner.opt_state, jnp.zeros((), bool)),
        jax.random.split(key_epochs, ppo_config.epochs))
    if ppo_config.std_decay_updates is not None:
        net_params = cap_log_std(net_params, log_std_cap(runner.update + 1, ppo_config,
                                                         policy_config))
    runner = runner.replace(net_params=net_params, opt_state=opt_state, key=key,
                            update=runner.update + 1)
    metrics = episode_summary(episodes)
    steps_taken = jnp.mean(parts.pop("steps_taken"))
    metrics.update({k: jnp.mean(v[-1]) for k, v in parts.items()})
    # Means over the whole update, not its last epoch.
    metrics["approx_kl_max"] = jnp.max(parts["approx_kl"])
    metrics["steps_taken"] = steps_taken
    metrics["explained_variance"] = explained
    metrics["log_std_mean"] = jnp.mean(net_params["params"]["log_std"])
    metrics["value_mean"] = (jnp.mean(transitions.team_value) if team else
                             masked_mean(transitions.value, transitions.active))
    if ppo_config.value_norm:
        metrics["return_mean"], metrics["return_std"] = value_norm.moments(
            runner.algo_state)
    return runner, metrics


def log_std_cap(update, ppo_config: PPOConfig, policy_config: PolicyConfig):
    """The annealed exploration's ceiling on the base log-std after `update` updates
    (scalar): ``init + (final - init) min(update / std_decay_updates, 1)``, from
    PolicyConfig.init_log_std to PPOConfig.final_log_std."""
    start, end = policy_config.init_log_std, ppo_config.final_log_std
    fraction = jnp.minimum(jnp.asarray(update, jnp.float32)
                           / ppo_config.std_decay_updates, 1.0)
    return start + (end - start) * fraction


def cap_log_std(net_params, cap):
    """`net_params` with the learned base log-std [A] (``params["log_std"]``) clipped to at
    most `cap`: a projection onto the annealed exploration's feasible set. A
    state-dependent offset (PolicyConfig.state_dependent_std) stays bounded around it."""
    inner = dict(net_params["params"])
    inner["log_std"] = jnp.minimum(inner["log_std"], cap)
    return {**net_params, "params": inner}


# Not donating the runner: a checkpoint of it may still be in flight when the next
# update starts.
compiled_update = jax.jit(update, static_argnames=("ppo_config", "policy_config"))

def compile_update(runner: RunnerState, env_params: env.EnvParams, ppo_config: PPOConfig,
                   policy_config: PolicyConfig):
    """(executable, compile seconds) of the PPO update for these shapes, shardings and
    configs (:func:`compile_cached`)."""
    return compile_cached(compiled_update, runner, env_params, ppo_config, policy_config)
