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
from jcbf.train.ppo.collect import collect
from jcbf.train.ppo.losses import gae_inputs, ppo_loss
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
    runner, transitions, episodes = collect(runner, env_params, ppo_config, policy_config)
    # The critic's value of the state the rollout reached, on that state's own tables
    # when the environment is capped (what the policy and the QP of that state see).
    last = jax.vmap(lambda s: policy.apply_graph(
        runner.net_params, policy_graph(s, env_params, policy_config), policy_config))(
        runner.env_state)
    team = ppo_config.objective == "team"
    rewards, values, ends = gae_inputs(transitions, ppo_config.objective, ppo_config.gamma)
    advantages, returns = compute_gae(rewards, values, ends,
                                      last.team_value if team else last.value,
                                      ppo_config.gamma, ppo_config.gae_lambda)
    if team:  # the team's advantage is every agent's: [T, E] -> [T, E, N]
        advantages = jnp.broadcast_to(advantages[..., None], transitions.active.shape)

    batch_size = ppo_config.num_envs * ppo_config.num_steps
    flat = lambda x: x.reshape((batch_size,) + x.shape[2:])
    # The loss reads the stored graphs; the states stay out of the shuffled minibatches.
    data = jax.tree.map(flat, (transitions.replace(state=None), advantages, returns))
    optimizer = make_optimizer(ppo_config)
    grad_fn = jax.value_and_grad(ppo_loss, has_aux=True)

    def minibatch_step(carry, minibatch):
        net_params, opt_state = carry
        batch, adv, ret = minibatch
        (_, parts), grads = grad_fn(net_params, batch, adv, ret, ppo_config, policy_config)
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
    metrics = episode_summary(episodes)
    metrics.update({k: jnp.mean(v[-1]) for k, v in parts.items()})
    metrics["value_mean"] = (jnp.mean(transitions.team_value) if team else
                             masked_mean(transitions.value, transitions.active))
    return runner, metrics


# Not donating the runner: a checkpoint of it may still be in flight when the next
# update starts.
compiled_update = jax.jit(update, static_argnames=("ppo_config", "policy_config"))

def compile_update(runner: RunnerState, env_params: env.EnvParams, ppo_config: PPOConfig,
                   policy_config: PolicyConfig):
    """(executable, compile seconds) of the PPO update for these shapes, shardings and
    configs (:func:`compile_cached`)."""
    return compile_cached(compiled_update, runner, env_params, ppo_config, policy_config)
