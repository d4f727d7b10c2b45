"""The ``env`` bench: batched rollouts, in agent-steps/s against the number of
environments E.

* fixed-CBF rollouts (:func:`jcbf.rollout.fixed_cbf_rollouts`, (zeta, eta) = (1, 1)) with
  the exact solver at every E, and with osqp (about 1000x slower: a few steps, one timed
  repeat) at the small E only;
* rollouts driven by the GNN policy (inference only: env + graph + GNN + QP, a freshly
  initialised :class:`jcbf.policies.OnlineCBF`, its mean action), as :mod:`jcbf.evaluate`
  runs them.

Each row is the best of `repeats` timed calls of the compiled rollout after a warm-up
(:mod:`jcbf.bench.timing`), compile time apart, with the shares of the QP statuses.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import policies as policy
from jcbf import rollout
from jcbf.bench.instances import FIXED_THETA, env_params, episode_keys, real_agents
from jcbf.bench.timing import (
    aot,
    check_repeats_and_seed,
    check_sizes,
    progress,
    time_compiled,
)
from jcbf.common.validate import check_int
from jcbf.config import PolicyConfig, SolverConfig, to_jsonable
from jcbf.model import env, qp
from jcbf.scenarios import Scenario


def _status_shares(status) -> dict[str, float]:
    status = np.asarray(status)
    return {name: float(np.mean(status == code)) for code, name in enumerate(qp.STATUS_NAMES)}


def _rollout_row(kind, params, num_envs, num_steps, timing, compile_s, status):
    agent_steps = num_envs * num_steps * real_agents(params)
    return {"kind": kind, "solver": params.solver.name, "envs": num_envs, "steps": num_steps,
            "agents": real_agents(params), "agent_steps_per_call": agent_steps,
            "agent_steps_per_s": agent_steps / timing["seconds_per_call"], **timing,
            "compile_s": compile_s, "status_shares": _status_shares(status)}


def bench_fixed_rollout(params: env.EnvParams, num_envs: int, num_steps: int, repeats: int,
                        seed: int = 0) -> dict[str, Any]:
    """agent-steps/s of :func:`jcbf.rollout.fixed_cbf_rollouts` (one parameter set,
    num_envs seeds), after a warm-up; compile time apart."""
    keys = episode_keys(seed, num_envs)
    theta = jnp.asarray([FIXED_THETA], jnp.float32)
    args = (keys, params, theta)
    compiled, compile_s = aot(rollout.fixed_cbf_rollouts, args, num_steps=num_steps)
    timing, (traj, _) = time_compiled(compiled, args, repeats)
    return _rollout_row("fixed_cbf", params, num_envs, num_steps, timing, compile_s,
                        traj.status)


def bench_policy_rollout(params: env.EnvParams, policy_config: PolicyConfig, num_envs: int,
                         num_steps: int, repeats: int, seed: int = 0) -> dict[str, Any]:
    """agent-steps/s of rollouts driven by the GNN policy (inference only: env + graph +
    GNN + QP; :class:`jcbf.policies.OnlineCBF` with freshly initialised parameters, its mean
    action), as :mod:`jcbf.evaluate` runs them."""
    net_params = policy.init(jax.random.PRNGKey(seed + 1), params, policy_config)
    online = policy.OnlineCBF(net_params=net_params, env_params=params, config=policy_config,
                              deterministic=True)
    keys = episode_keys(seed, num_envs)
    args = (keys, params, online)
    compiled, compile_s = aot(rollout.policy_rollouts, args, num_steps=num_steps)
    timing, (traj, _) = time_compiled(compiled, args, repeats)
    return _rollout_row("policy", params, num_envs, num_steps, timing, compile_s, traj.status)


def check_env_inputs(envs: Iterable[int], steps: int, osqp_envs: Iterable[int],
                     osqp_steps: int, policy_envs: Iterable[int], repeats: int, seed: int
                     ) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
    """Validate :func:`bench_env`'s arguments (InputError naming the field); returns
    (envs, the osqp envs among them, policy_envs)."""
    envs = check_sizes("envs", envs)
    osqp_envs = tuple(e for e in check_sizes("osqp_envs", osqp_envs, allow_empty=True)
                      if e in envs)
    policy_envs = check_sizes("policy_envs", policy_envs, allow_empty=True)
    check_int("steps", steps, 1)
    check_int("osqp_steps", osqp_steps, 1)
    check_repeats_and_seed(repeats, seed)
    return envs, osqp_envs, policy_envs


def bench_env(scenario: Scenario, envs, steps: int, osqp_envs, osqp_steps: int,
              policy_envs, policy_config: PolicyConfig, repeats: int, seed: int = 0
              ) -> dict[str, Any]:
    """Rows for fixed-CBF rollouts (exact at `envs`, osqp at `osqp_envs`) and for
    policy-driven rollouts (exact at `policy_envs`)."""
    envs, osqp_envs, policy_envs = check_env_inputs(envs, steps, osqp_envs, osqp_steps,
                                                    policy_envs, repeats, seed)
    rows, skipped = [], []
    exact = env_params(scenario, SolverConfig(name="exact"))
    osqp = env_params(scenario, SolverConfig(name="osqp"))
    for e in envs:
        progress(f"env: fixed-CBF rollouts, exact, E = {e} x {steps} steps ...")
        rows.append(bench_fixed_rollout(exact, e, steps, repeats, seed))
        if e in osqp_envs:
            progress(f"env: fixed-CBF rollouts, osqp, E = {e} x {osqp_steps} steps ...")
            # osqp is ~1000x slower: one timed repeat of a few steps.
            rows.append(bench_fixed_rollout(osqp, e, osqp_steps, 1, seed))
        else:
            skipped.append({"kind": "fixed_cbf", "solver": "osqp", "envs": e,
                            "reason": "not in osqp_envs (osqp is ~1000x slower)"})
    for e in policy_envs:
        progress(f"env: policy rollouts (GNN), exact, E = {e} x {steps} steps ...")
        rows.append(bench_policy_rollout(exact, policy_config, e, steps, repeats, seed))
    rate = {(r["kind"], r["solver"], r["envs"]): r["agent_steps_per_s"] for r in rows}
    exact_vs_osqp = {str(e): rate[("fixed_cbf", "exact", e)] / rate[("fixed_cbf", "osqp", e)]
                     for e in envs if ("fixed_cbf", "osqp", e) in rate}
    return {
        "scenario": scenario.name, "cbf_params_fixed": list(FIXED_THETA),
        "policy_config": to_jsonable(policy_config),
        "rows": rows, "skipped": skipped,
        "exact_vs_osqp_agent_steps": exact_vs_osqp,
    }
