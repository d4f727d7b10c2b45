"""The ``train`` bench: full PPO updates, a profile of one update, and its memory.

* Throughput: agent-steps/s through :func:`jcbf.train.ppo.compile_update`'s executable
  (agent-steps per update = num_envs x num_steps x agents; rollout + GAE + epochs x
  minibatches), best of `repeats` calls after a warm-up, compile time apart, one row per
  PPOConfig (the default one and a larger E in ``make bench``).
* Profile (:func:`profile_update`): the update split into QP / GNN / env / PPO by timing
  separately-jitted pieces at the update's shapes on the rollout's own states, an
  estimate by subtraction (:data:`PROFILE_METHOD`).
* Memory: XLA's memory analysis of the compiled update and the process's peak RSS.
* Arithmetic (:func:`arithmetic_share`): the update's flops (from its pieces) per second,
  next to a dense matmul timed in the same process: the share of the machine that
  training uses (:data:`ARITHMETIC_METHOD`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import optax

from jcbf import policies as policy
from jcbf import train
from jcbf.bench.costs import cost_figures
from jcbf.bench.instances import env_params, real_agents
from jcbf.bench.timing import (
    aot,
    check_repeats_and_seed,
    progress,
    rss_peak_bytes,
    time_compiled,
)
from jcbf.common.errors import InputError
from jcbf.config import PolicyConfig, PPOConfig, SolverConfig, to_jsonable
from jcbf.model import controller, env, qp
from jcbf.scenarios import Scenario
from jcbf.train import ppo

PROFILE_METHOD = (
    "estimate by subtraction from separately-jitted pieces at the update's shapes, run on "
    "the rollout's own states: qp = T scanned batched solves of the [E, N] problems; gnn = "
    "T scanned policy forward passes (+ sample, log-prob) on [E] states; env = T scanned "
    "vmapped env.step calls minus qp; rollout_other = ppo.collect - gnn - env.step "
    "(auto-reset, episode statistics, buffers); ppo = whole update - ppo.collect (GAE, "
    "last value, epochs x minibatches of loss + grad + Adam). Best of repeats each.")


def train_runner(params, ppo_config: PPOConfig, policy_config: PolicyConfig, seed: int):
    """A fresh PPO runner for `params`, sharded as jcbf.train places it."""
    runner = ppo.init_runner(jax.random.PRNGKey(seed), params, ppo_config, policy_config)
    return train.shard_runner(runner, train.env_mesh())


def bench_train_update(params, ppo_config: PPOConfig, policy_config: PolicyConfig,
                       repeats: int, seed: int = 0):
    """agent-steps/s through full PPO updates (:func:`jcbf.train.ppo.compile_update`'s
    executable), the update's XLA memory analysis and the process's peak RSS after it.
    Returns (row, runner, seconds per update)."""
    runner = train_runner(params, ppo_config, policy_config, seed)
    executable, compile_s = ppo.compile_update(runner, params, ppo_config, policy_config)
    timing, _ = time_compiled(executable, (runner, params), repeats, min_repeat_s=0.0)
    agent_steps = ppo_config.num_envs * ppo_config.num_steps * real_agents(params)
    mem = executable.memory_analysis()
    memory = None
    if mem is not None:
        memory = {"temp_bytes": int(mem.temp_size_in_bytes),
                  "argument_bytes": int(mem.argument_size_in_bytes),
                  "output_bytes": int(mem.output_size_in_bytes),
                  "alias_bytes": int(mem.alias_size_in_bytes)}
        memory["xla_total_bytes"] = (memory["temp_bytes"] + memory["argument_bytes"]
                                     + memory["output_bytes"])
    row = {"num_envs": ppo_config.num_envs, "num_steps": ppo_config.num_steps,
           "epochs": ppo_config.epochs, "minibatches": ppo_config.minibatches,
           "agents": real_agents(params), "agent_steps_per_update": agent_steps,
           "agent_steps_per_s": agent_steps / timing["seconds_per_call"],
           "env_steps_per_s": agent_steps / real_agents(params) / timing["seconds_per_call"],
           **timing, "compile_s": compile_s, "memory": memory,
           "process_peak_rss_bytes": rss_peak_bytes()}
    return row, runner, timing["seconds_per_call"]


def _problems_of(states, theta, params):
    """The agents' QPs [T, E, N] at stored states [T, E] and parameters [T, E, N, 4]."""
    per_env = jax.vmap(controller.agent_problems, in_axes=(0, 0, None))
    return jax.vmap(per_env, in_axes=(0, 0, None))(states, theta, params)


def _qp_piece(problems, params):
    """What the rollout's QPs cost: T batched solves of [E, N] problems in a scan."""
    solve = jax.vmap(jax.vmap(lambda p: qp.solve(p, params.solver)))

    def body(carry, p):
        sol = solve(p)
        return carry, (sol.u, sol.status)

    return jax.lax.scan(body, None, problems)[1]


def _gnn_piece(net_params, states, key, params, policy_config):
    """What the rollout's policy inference costs: T forward passes on [E] states, plus
    the action sample and its log-probability, in a scan."""
    apply = jax.vmap(policy.apply, in_axes=(None, 0, None, None))

    def body(k, state):
        k, k_action = jax.random.split(k)
        out = apply(net_params, state, params, policy_config)
        z = policy.sample(k_action, out.mean, out.log_std)
        return k, (z, policy.log_prob_raw(z, out.mean, out.log_std), out.value)

    return jax.lax.scan(body, key, states)[1]


def _step_piece(states, theta, params):
    """What the rollout's env.step calls cost (QP included): T vmapped steps in a scan."""
    step = jax.vmap(env.step, in_axes=(0, 0, None))
    return jax.lax.scan(lambda c, x: (c, step(x[0], x[1], params)), None, (states, theta))[1]


def profile_update(params, ppo_config: PPOConfig, policy_config: PolicyConfig, runner,
                   update_s: float, repeats: int) -> dict[str, Any]:
    """One update split into QP, GNN, env and PPO, by timing separately-jitted pieces at
    the update's shapes on the rollout's own states (an estimate by subtraction):

    * rollout = ``jcbf.train.ppo.collect`` alone; ppo = update - rollout (GAE, the
      last value pass, epochs x minibatches of loss + grad + Adam);
    * qp = the rollout's T batched solves of [E, N] problems, alone;
    * gnn = the rollout's T policy forward passes (+ sample, log-prob), alone;
    * env = the T vmapped env.step calls with the stored parameters, minus qp;
    * rollout_other = rollout - gnn - env.step (auto-reset, episode statistics, the scan's
      buffers).

    Pieces compiled apart fuse differently from the whole, so the parts need not add up
    exactly; rollout_other absorbs the difference and can come out slightly negative.
    """
    rollout_c, _ = aot(ppo.collect, (runner, params), ppo_config=ppo_config,
                       policy_config=policy_config)
    rollout_t, (_, transitions, _) = time_compiled(rollout_c, (runner, params), repeats, 0.0)
    states = transitions.state
    theta = jax.jit(policy.to_cbf_params)(transitions.z)
    problems = jax.jit(_problems_of)(states, theta, params)
    qp_c, _ = aot(_qp_piece, (problems, params))
    qp_t, _ = time_compiled(qp_c, (problems, params), repeats, 0.0)
    gnn_args = (runner.net_params, states, jax.random.PRNGKey(0), params)
    gnn_c, _ = aot(_gnn_piece, gnn_args, policy_config=policy_config)
    gnn_t, _ = time_compiled(gnn_c, gnn_args, repeats, 0.0)
    step_c, _ = aot(_step_piece, (states, theta, params))
    step_t, _ = time_compiled(step_c, (states, theta, params), repeats, 0.0)
    t_rollout, t_qp = rollout_t["seconds_per_call"], qp_t["seconds_per_call"]
    t_gnn, t_step = gnn_t["seconds_per_call"], step_t["seconds_per_call"]
    pieces = {
        "qp": t_qp,
        "gnn": t_gnn,
        "env": t_step - t_qp,
        "rollout_other": t_rollout - t_gnn - t_step,
        "ppo": update_s - t_rollout,
    }
    return {
        "num_envs": ppo_config.num_envs, "num_steps": ppo_config.num_steps,
        "qp_problems_per_update": ppo_config.num_envs * ppo_config.num_steps
        * params.num_agents,
        "update_s": update_s,
        "measured_s": {"rollout": t_rollout, "qp_alone": t_qp, "gnn_alone": t_gnn,
                       "env_step_alone": t_step},
        "seconds_per_update": pieces,
        "percent_of_update": {k: 100.0 * v / update_s for k, v in pieces.items()},
        "method": PROFILE_METHOD,
    }


def check_train_inputs(configs: Sequence[PPOConfig], repeats: int, seed: int) -> None:
    """Validate :func:`bench_train`'s arguments (InputError naming the field)."""
    if not configs:
        raise InputError.for_field("configs", "must hold at least one PPOConfig, got none")
    check_repeats_and_seed(repeats, seed)


def bench_train(scenario: Scenario, configs, policy_config: PolicyConfig, repeats: int,
                profile: bool = True, seed: int = 0) -> dict[str, Any]:
    """Train rows (one per PPOConfig), the profile of the first config's update, and the
    memory figures of the first config (the default PPOConfig unless told otherwise)."""
    check_train_inputs(configs, repeats, seed)
    params = env_params(scenario, SolverConfig(name="exact"))
    rows, prof = [], None
    for i, config in enumerate(configs):
        progress(f"train: PPO update, {config.num_envs} envs x {config.num_steps} steps "
                 f"(compiling) ...")
        row, runner, update_s = bench_train_update(params, config, policy_config, repeats,
                                                   seed)
        rows.append(row)
        progress("train: the update's flops against a dense matmul ...")
        row["arithmetic"] = arithmetic_share(params, config, policy_config, runner,
                                             update_s, repeats)
        if i == 0 and profile:
            progress("train: profile of the update (QP / GNN / env / PPO) ...")
            prof = profile_update(params, config, policy_config, runner, update_s, repeats)
    first = rows[0]
    memory = {"num_envs": first["num_envs"], "num_steps": first["num_steps"],
              **(first["memory"] or {}), "process_peak_rss_bytes":
              first["process_peak_rss_bytes"],
              "note": "XLA memory analysis of the compiled update (temp + argument + output; "
                      "argument and output are the runner and metrics, not donated); RSS "
                      "is ru_maxrss, this process's peak so far when the update had run"}
    return {"scenario": scenario.name, "policy_config": to_jsonable(policy_config),
            "rows": rows, "profile": prof, "memory": memory}


ARITHMETIC_METHOD = (
    "update flops = num_steps x flops(one collection step) + epochs x minibatches x "
    "flops(one minibatch: loss, gradient and Adam) + flops(the final value pass and GAE), "
    "each from XLA's cost analysis of that piece compiled alone (XLA counts a loop body "
    "once, so the whole update's own figure undercounts); achieved = update flops / "
    "measured seconds per update; reference = a dense f32 matmul of MATMUL_SIZE^2 timed in "
    "the same process (2 n^3 flops per call); share = achieved / reference.")
MATMUL_SIZE = 2048


def update_flops(params, ppo_config: PPOConfig, policy_config: PolicyConfig,
                 runner) -> dict[str, float]:
    """The flops of one PPO update, from its pieces (:data:`ARITHMETIC_METHOD`)."""
    one_step = dataclasses.replace(ppo_config, num_steps=1)
    collect, _ = aot(ppo.collect, (runner, params), ppo_config=one_step,
                     policy_config=policy_config)
    per_step = flops_of(collect)
    _, transitions, _ = jax.eval_shape(
        lambda r: ppo.collect(r, params, ppo_config, policy_config), runner)
    size = ppo_config.num_envs * ppo_config.num_steps // ppo_config.minibatches
    lead = lambda x: jax.ShapeDtypeStruct((size,) + x.shape[2:], x.dtype)
    batch = jax.tree.map(lead, transitions.replace(state=None))
    team = ppo_config.objective == "team"
    adv = jax.ShapeDtypeStruct(batch.active.shape, jax.numpy.float32)
    ret = jax.ShapeDtypeStruct(batch.team_value.shape if team else batch.value.shape,
                               jax.numpy.float32)
    optimizer = ppo.make_optimizer(ppo_config)

    def minibatch(net_params, opt_state, b, a, r):
        grads = jax.grad(lambda p: ppo.ppo_loss(p, b, a, r, ppo_config, policy_config)[0])(
            net_params)
        updates, opt_state = optimizer.update(grads, opt_state, net_params)
        return optax.apply_updates(net_params, updates), opt_state

    step, _ = aot(minibatch, (runner.net_params, runner.opt_state, batch, adv, ret))
    per_minibatch = flops_of(step)
    last, _ = aot(lambda r: jax.vmap(policy.apply, in_axes=(None, 0, None, None))(
        r.net_params, r.env_state, params, policy_config), (runner,))
    rest = flops_of(last)
    total = (ppo_config.num_steps * per_step
             + ppo_config.epochs * ppo_config.minibatches * per_minibatch + rest)
    return {"collect_step": per_step, "minibatch": per_minibatch, "last_values": rest,
            "update": total}


def flops_of(compiled) -> float:
    """XLA's flop count of an executable (0 when the backend gives none)."""
    return float(cost_figures(compiled)["flops"])


def matmul_flops_per_s(repeats: int, size: int = MATMUL_SIZE) -> float:
    """Dense f32 ``a @ b`` of [size, size] operands: flops per second, best of repeats."""
    key_a, key_b = jax.random.split(jax.random.PRNGKey(0))
    a = jax.random.normal(key_a, (size, size), jax.numpy.float32)
    b = jax.random.normal(key_b, (size, size), jax.numpy.float32)
    compiled, _ = aot(jax.numpy.matmul, (a, b))
    timing, _ = time_compiled(compiled, (a, b), repeats)
    return 2.0 * size**3 / timing["seconds_per_call"]


def arithmetic_share(params, ppo_config: PPOConfig, policy_config: PolicyConfig, runner,
                     update_s: float, repeats: int) -> dict[str, Any]:
    """The share of this machine's dense arithmetic that a PPO update uses."""
    flops = update_flops(params, ppo_config, policy_config, runner)
    achieved = flops["update"] / update_s
    reference = matmul_flops_per_s(repeats)
    return {"update_flops": flops, "seconds_per_update": update_s,
            "achieved_flops_per_s": achieved, "matmul_size": MATMUL_SIZE,
            "matmul_flops_per_s": reference, "share_of_matmul": achieved / reference,
            "method": ARITHMETIC_METHOD}
