"""Analytic policy gradients through the environment and the QP (``--algo apg``).

A short-horizon actor-critic in the manner of SHAC (Xu et al., *Accelerated Policy
Learning with Parallel Differentiable Simulation*, ICLR 2022): every update, each of E
environments advances H steps under the *mean* of the GNN policy (deterministic;
exploration comes from the many environments and their perturbed layouts), and the actor
follows ``jax.grad`` of

    J = 1/(E H) sum_e [ sum_{t<H} gamma^(t - t0) r_t  +  gamma^(H - t0) V(s_H) ]

through :func:`jcbf.model.env.step` and the QP's KKT gradient (:mod:`jcbf.model.qp.kkt`),
where r_t is the (scaled) team reward, t0 the step at which the environment's episode
started inside the window (0 otherwise) and V the team critic, whose parameters are held
fixed in J. The gradient stops at the window's start (the carried state) and at every
reset; an episode cut by the time cap is bootstrapped with V of the state it reached, one
that ended with every agent at its goal is not. The critic then regresses on TD(lambda)
targets of the window's rewards, computed as PPO's (:func:`jcbf.train.returns.compute_gae`),
with its own Adam and clip. Both optimisers are in ``RunnerState.opt_state`` as
``{"actor": ..., "critic": ...}``.

**Where the gradient carries no information** (measured every update, logged as rates of
agent-steps; see README "Training through the QP"):

* ``infeasible_rate``: the QP had no solution, u = 0 whatever theta (zero gradient);
* ``frozen_rate``: the agent had reached its goal and stands still (zero gradient);
* ``clamped_rate``: a barrier row with h <= 0 (overlap), where alpha(h) = 0 is flat in
  zeta and eta (:func:`jcbf.model.cbf.class_k`);
* ``corner_rate`` / ``weak_rate``: degenerate active sets: three or more polygon rows
  tight at u* (the KKT system is regularised there), or a tight row with a zero
  multiplier (the gradient is one-sided).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from jcbf import policies as policy
from jcbf.config import APGConfig, PolicyConfig
from jcbf.model import controller as ctrl
from jcbf.model import env, qp
from jcbf.rollout.step import env_tables, policy_graph, policy_step
from jcbf.train.compile import compile_cached
from jcbf.train.episodes import episode_summary, restart_done, track_episodes, zero_stats
from jcbf.train.returns import compute_gae
from jcbf.train.state import (
    ACTOR_KEYS,
    RunnerState,
    fresh_runner_program,
    reset_environments,
)

# Environments whose QPs are re-solved for the gradient-informativeness rates.
DIAGNOSTIC_ENVS = 8
TIGHT_TOL = 1e-5


def split_params(net_params):
    """(actor, critic) subtrees of the flax variables {"params": {...}}."""
    params = net_params["params"]
    actor = {k: v for k, v in params.items() if k in ACTOR_KEYS}
    critic = {k: v for k, v in params.items() if k not in ACTOR_KEYS}
    return actor, critic


def merge_params(actor, critic):
    return {"params": {**actor, **critic}}


def optimizers(config: APGConfig):
    actor = optax.chain(optax.clip_by_global_norm(config.max_grad_norm),
                        optax.adam(config.learning_rate, eps=1e-5))
    critic = optax.chain(optax.clip_by_global_norm(config.critic_max_grad_norm),
                         optax.adam(config.critic_learning_rate, eps=1e-5))
    return actor, critic


def init_apg_runner(key: jax.Array, env_params: env.EnvParams, config: APGConfig,
                    policy_config: PolicyConfig) -> RunnerState:
    """Fresh policy, both optimisers and E environments with staggered clocks (as
    :func:`jcbf.train.ppo.state.init_runner` does for PPO, and for the same reason)."""
    _, key_env, _, _ = jax.random.split(key, 4)
    env_state = reset_environments(key_env, env_params, config.num_envs)
    return _fresh_runner(key, env_state, env_params, config, policy_config)


def _init(key, env_state, env_params, config: APGConfig, policy_config: PolicyConfig):
    """init_apg_runner around its reset environments (one program)."""
    key_net, _, key_clock, key_run = jax.random.split(key, 4)
    net_params = policy.init(key_net, env_params, policy_config)
    actor, critic = split_params(net_params)
    actor_opt, critic_opt = optimizers(config)
    clocks = jax.random.randint(key_clock, (config.num_envs,), 0, env_params.max_steps,
                                dtype=env_state.t.dtype)
    return RunnerState(
        net_params=net_params,
        opt_state={"actor": actor_opt.init(actor), "critic": critic_opt.init(critic)},
        env_state=env_state.replace(t=clocks),
        stats=zero_stats(config.num_envs, env_params.num_agents, whole=False),
        key=key_run, update=jnp.zeros((), jnp.int32))


_fresh_runner = fresh_runner_program(_init)


def _window(actor, critic, runner: RunnerState, env_params, config: APGConfig,
            policy_config: PolicyConfig, key):
    """-J and what the critic and the logs need (see the module docstring)."""
    net = merge_params(actor, jax.lax.stop_gradient(critic))
    actor_policy = policy.OnlineCBF(net, env_params, policy_config, deterministic=True)
    # One environment's step, vmapped: the tables once, the mean action on them, env.step.
    step = jax.vmap(lambda s: policy_step(None, s, env_params, actor_policy))
    value_of = jax.vmap(lambda s: policy.apply_graph(
        net, policy_graph(s, env_params, policy_config), policy_config))
    gamma = config.gamma
    num_envs = config.num_envs

    def one_step(carry, step_key):
        state, stats, discount, total = carry
        result = step(state)
        next_state, reward, done, info = result.state, result.reward, result.done, result.info
        graph, out, theta = result.graph, result.decision.output, result.cbf_params
        team_reward = jnp.sum(reward, axis=-1) * config.reward_scale
        total = total + discount * team_reward
        truncated = done & ~jnp.all(next_state.reached, axis=-1)
        tail = value_of(next_state)
        bootstrap = jnp.where(truncated, tail.team_value, 0.0)
        total = total + discount * gamma * bootstrap
        stats, episode = track_episodes(stats, state, next_state, reward, done, info,
                                        env_params)
        frozen = state.reached & env_params.agent_mask
        record = {"graph": jax.lax.stop_gradient(graph),
                  "reward": jax.lax.stop_gradient(team_reward + gamma * bootstrap),
                  "value": jax.lax.stop_gradient(out.team_value), "done": done,
                  "state": jax.lax.stop_gradient(state),
                  "theta": jax.lax.stop_gradient(theta),
                  "infeasible": ~info["feasible"] & ~frozen & env_params.agent_mask,
                  "frozen": frozen}
        next_state, stats = restart_done(step_key, next_state, stats, done, env_params)
        discount = jnp.where(done, 1.0, discount * gamma)
        return (next_state, stats, discount, total), (record, episode)

    carry = (runner.env_state, runner.stats, jnp.ones(num_envs), jnp.zeros(num_envs))
    (state, stats, discount, total), (records, episodes) = jax.lax.scan(
        one_step, carry, jax.random.split(key, config.horizon))
    last = value_of(state)
    total = total + discount * last.team_value
    loss = -jnp.sum(total) / (num_envs * config.horizon)
    aux = {"records": records, "episodes": episodes, "state": state, "stats": stats,
           "last_value": jax.lax.stop_gradient(last.team_value)}
    return loss, aux


def informativeness(records, env_params: env.EnvParams) -> dict[str, jax.Array]:
    """Rates (per real agent-step) where the gradient carries no information, from the
    window's first DIAGNOSTIC_ENVS environments (their QPs re-solved, forward only)."""
    real = env_params.agent_mask
    count = lambda x: jnp.sum(x) / jnp.maximum(jnp.sum(jnp.broadcast_to(real, x.shape)), 1)
    sub = jax.tree.map(lambda x: x[:, :DIAGNOSTIC_ENVS], (records["state"], records["theta"],
                                                          records["frozen"]))
    states, thetas, frozen = sub

    def per_state(state, theta):
        tables = env_tables(state, env_params)
        problems = ctrl.agent_problems(state, theta, env_params, None, tables)
        overlap = env.in_collision(state.positions, state.obstacles, env_params, tables)

        corner, weak = jax.vmap(lambda p: degenerate_active_set(p, env_params.solver))(
            problems)
        return corner, weak, overlap

    corner, weak, overlap = jax.vmap(jax.vmap(per_state))(states, thetas)
    moving = real & ~frozen
    return {"infeasible_rate": count(records["infeasible"]),
            "frozen_rate": count(records["frozen"]),
            "clamped_rate": count(overlap & moving),
            "corner_rate": count(corner & moving),
            "weak_rate": count(weak & moving)}


def degenerate_active_set(problem: qp.CLFCBFQP, solver) -> tuple[jax.Array, jax.Array]:
    """(corner, weak) [] bool for one solved QP: three or more polygon rows (CBF and box;
    not the CLF row) tight at u*, where the KKT system is singular and regularised; or a
    tight polygon row with a zero multiplier, where the active set can change under any
    perturbation and the gradient is one-sided. Both False for an unsolved QP."""
    sol = qp.solve(problem, solver)
    _, a, b, mask = qp.inequality_form(problem)
    x = jnp.concatenate([sol.u, sol.delta[None]])
    tight = mask & (jnp.abs(b - a @ x) <= TIGHT_TOL * (1.0 + jnp.abs(b)))
    polygon = tight.at[0].set(False)  # the CLF row is not an edge of the polygon
    corner = jnp.sum(polygon) >= 3
    weak = jnp.any(polygon & (sol.multipliers <= 1e-9))
    return corner & sol.feasible, weak & sol.feasible


def critic_loss(critic, actor, graphs, returns, policy_config):
    net = merge_params(jax.lax.stop_gradient(actor), critic)
    out = jax.vmap(policy.apply_graph, in_axes=(None, 0, None))(net, graphs, policy_config)
    return jnp.mean((out.team_value - returns) ** 2)


def apg_update(runner: RunnerState, env_params: env.EnvParams, config: APGConfig,
               policy_config: PolicyConfig):
    """One APG update: the window's gradient step of the actor, then the critic's
    regression on its TD(lambda) targets. Returns (runner, metrics)."""
    actor, critic = split_params(runner.net_params)
    actor_opt, critic_opt = optimizers(config)
    key, key_window, key_critic = jax.random.split(runner.key, 3)
    (loss, aux), grads = jax.value_and_grad(_window, has_aux=True)(
        actor, critic, runner, env_params, config, policy_config, key_window)
    grad_norm = optax.tree.norm(grads)
    finite = jnp.isfinite(grad_norm)
    # A non-finite gradient (never seen; tests/test_apg.py checks degenerate states) skips
    # the step instead of poisoning the parameters.
    grads = jax.tree.map(lambda g: jnp.where(finite, g, 0.0), grads)
    updates, actor_state = actor_opt.update(grads, runner.opt_state["actor"], actor)
    actor = optax.apply_updates(actor, updates)

    records = aux["records"]
    _, returns = compute_gae(records["reward"], records["value"], records["done"],
                             aux["last_value"], config.gamma, config.td_lambda)
    batch = config.num_envs * config.horizon
    flat = lambda x: x.reshape((batch,) + x.shape[2:])
    data = jax.tree.map(flat, (records["graph"], returns))
    critic_grad = jax.value_and_grad(critic_loss)

    def minibatch(carry, part):
        critic, state = carry
        graphs, target = part
        value_loss, g = critic_grad(critic, actor, graphs, target, policy_config)
        updates, state = critic_opt.update(g, state, critic)
        return (optax.apply_updates(critic, updates), state), value_loss

    def epoch(carry, k):
        order = jax.random.permutation(k, batch)
        parts = jax.tree.map(
            # Explicit sizes, not -1: a layout without obstacles has empty graph arrays
            # ([batch, 0, F]), whose -1 reshape is undefined.
            lambda x: x[order].reshape((config.critic_minibatches,
                                        batch // config.critic_minibatches) + x.shape[1:]),
            data)
        return jax.lax.scan(minibatch, carry, parts)

    (critic, critic_state), value_losses = jax.lax.scan(
        epoch, (critic, runner.opt_state["critic"]),
        jax.random.split(key_critic, config.critic_epochs))
    runner = runner.replace(
        net_params=merge_params(actor, critic),
        opt_state={"actor": actor_state, "critic": critic_state},
        env_state=aux["state"], stats=aux["stats"], key=key, update=runner.update + 1)
    metrics = episode_summary(aux["episodes"])
    metrics.update({"actor_loss": loss, "grad_norm": grad_norm,
                    "grad_finite": finite.astype(jnp.float32),
                    "value_loss": jnp.mean(value_losses[-1]),
                    "value_mean": jnp.mean(records["value"])})
    metrics.update(informativeness(records, env_params))
    return runner, metrics


compiled_apg_update = jax.jit(apg_update, static_argnames=("config", "policy_config"))

def compile_apg_update(runner: RunnerState, env_params: env.EnvParams, config: APGConfig,
                       policy_config: PolicyConfig):
    """(executable, compile seconds), ahead of time and cached per process, as PPO's
    (:func:`jcbf.train.compile.compile_cached`)."""
    return compile_cached(compiled_apg_update, runner, env_params, config, policy_config)
