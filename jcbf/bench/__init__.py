"""Benchmarks and CI speed gates, one subcommand each (DESIGN 6).

CLI::

    python -m jcbf.bench qp [--json PATH] [--batches 1,1024,4096,65536]
                            [--osqp-batches 1,1024,4096] [--repeats 3] [--seed 0]
    python -m jcbf.bench env|train|reference|all [--json PATH] [--quick] [...]
    python -m jcbf.bench gates [--update-baseline] [--json PATH]

Throughput is in **agent-steps/s** throughout (one agent's QP and step = one agent-step),
timed after a warm-up call with ``block_until_ready``, best of a few repeats; compile time
(``jax.jit(f).lower(...).compile()``) is reported apart. The scenario is ``poc`` (4 agents,
4 obstacles) unless ``--scenario`` says otherwise.

* ``qp``: the batched QP solvers side by side on realistic per-agent problems (random local
  states of 4 agents and 8 obstacles, K = 12 CBF rows, float32, rows built by
  :func:`jcbf.model.cbf.agent_qp`): QPs/s, compile time, XLA's flops per QP. OSQP runs on the
  smaller batches only; the batches it skips are listed.
* ``env``: fixed-CBF rollouts (:func:`jcbf.rollout.fixed_cbf_rollouts`, (zeta, eta) =
  (1, 1)) at E environments for the exact solver (osqp at the small E only, few steps),
  and rollouts driven by the GNN policy (inference only: env + graph + GNN + QP, a freshly
  initialised :class:`jcbf.policies.OnlineCBF`).
* ``train``: full PPO updates (:func:`jcbf.train.ppo.compile_update`'s executable; agent-steps
  per update = num_envs x num_steps x agents) at the default PPOConfig and one larger E,
  a profile of one update split into QP / GNN / env / PPO (an estimate by subtraction, see
  :func:`profile_update`), and the update's memory (XLA memory analysis, process RSS).
* ``reference``: the research-code baseline, :mod:`jcbf.bench.reference` (a NumPy/Python loop,
  one Clarabel solve per agent per step) on one episode, its controls checked against
  env.step's; ``env``, ``train`` and ``all`` measure it too, in the same process, and
  report their ratios to it.
* ``all`` (``make bench``): everything above; ``ratios`` in the JSON holds
  rollout_vs_reference, train_vs_reference and exact_vs_osqp.
* ``gates``: the deterministic figures that ``tests/test_perf_gates.py`` compares with
  ``tests/data/perf_baseline.json`` (XLA cost analysis and HLO size of one env step, one
  QP batch and one PPO update, and compile counts); ``--update-baseline`` rewrites the file.

``--quick`` runs everything at tiny sizes (tests, CI smoke). Subcommands register in
:data:`SUBCOMMANDS`: a function that adds their arguments and one that runs them.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import policies as policy
from jcbf import rollout, scenarios
from jcbf.cli.common import cli_main
from jcbf.common.errors import InputError
from jcbf.config import ControllerConfig, SolverConfig, to_jsonable
from jcbf.model import cbf, controller, env, qp
from jcbf.model.qp import exact
from jcbf.policies import PolicyConfig
from jcbf.scenarios import Scenario
from jcbf.train import ppo
from jcbf.train.ppo import PPOConfig

BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"

QP_BATCHES = (1, 1024, 4096, 65536)
OSQP_BATCHES = (1, 1024, 4096)
NUM_AGENTS = 4  # the agent itself and 3 others: its own row is masked, as in the env
NUM_OBSTACLES = 8
# A timed repeat runs the solver this long at least (several calls for small batches),
# so that the per-call figure is not one timer tick.
MIN_REPEAT_S = 0.2
# The fixed-CBF parameters of the env bench and the reference: (zeta, eta) = (1, 1).
FIXED_THETA = (1.0, 1.0, 1.0, 1.0)
# Targets (2-core CPU), reported against, not enforced.
ROLLOUT_TARGET = 5_000
TRAIN_TARGET = 1_000


# --- instances ---------------------------------------------------------------------

def realistic_problems(key: jax.Array, batch: int, config: ControllerConfig | None = None,
                       num_agents: int = NUM_AGENTS, num_obstacles: int = NUM_OBSTACLES):
    """`batch` per-agent QPs from random local states; a CLFCBFQP with leading axis batch.

    The agent sits in a 6 m square arena, its goal up to 7.5 m away, the other agents
    within 3 m (moving at up to u_max per axis), obstacle centres 0.55-3.5 m away;
    neighbours are those within sigma, as in jcbf.model.graph. CBF parameters are uniform in
    their ranges (zeta in [0.1, 10], eta in [1, 2]). `config` defaults to the paper's.
    """
    config = ControllerConfig() if config is None else config

    def one(k):
        ks = jax.random.split(k, 8)
        p = jax.random.uniform(ks[0], (2,), minval=-3.0, maxval=3.0)
        angle = jax.random.uniform(ks[1], (1 + num_agents + num_obstacles,),
                                   maxval=2 * math.pi)
        direction = jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)
        goal = p + jax.random.uniform(ks[2], (), maxval=7.5) * direction[0]
        dist_a = jax.random.uniform(ks[3], (num_agents,), minval=0.2, maxval=3.0)
        positions = (p + dist_a[:, None] * direction[1:1 + num_agents]).at[0].set(p)
        velocities = jax.random.uniform(ks[4], (num_agents, 2), minval=-config.u_max,
                                        maxval=config.u_max)
        dist_o = jax.random.uniform(ks[5], (num_obstacles,), minval=0.55, maxval=3.5)
        obstacles = p + dist_o[:, None] * direction[1 + num_agents:]
        zetas = jax.random.uniform(ks[6], (2,), minval=0.1, maxval=10.0)
        etas = jax.random.uniform(ks[7], (2,), minval=1.0, maxval=2.0)
        agent_radii = jnp.full((num_agents,), 0.15)
        obstacle_radii = jnp.full((num_obstacles,), 0.5)
        agent_nbr = (jnp.linalg.norm(positions - p, axis=1) <= config.sigma).at[0].set(False)
        obstacle_nbr = jnp.linalg.norm(obstacles - p, axis=1) - obstacle_radii <= config.sigma
        return cbf.agent_qp(p, goal, 0.15, positions, velocities, agent_radii, agent_nbr,
                            obstacles, obstacle_radii, obstacle_nbr,
                            jnp.concatenate([zetas, etas]), eps=config.eps,
                            u_max=config.u_max, xi=config.xi)

    return jax.jit(jax.vmap(one))(jax.random.split(key, batch))


# --- timing --------------------------------------------------------------------------

def _batched_solver(solver: SolverConfig) -> Callable:
    return jax.vmap(lambda problem: qp.solve(problem, solver))


def _flops(compiled, batch: int) -> float | None:
    analysis = compiled.cost_analysis()
    if isinstance(analysis, (list, tuple)):  # older jax: one dict per computation
        analysis = analysis[0] if analysis else {}
    flops = (analysis or {}).get("flops")
    return None if flops is None else float(flops) / batch


def _flops_per_qp(solver: SolverConfig, problems, compiled) -> float | None:
    """XLA's flops per QP. Cost analysis counts a loop body once, so for a batch that the
    exact solver runs in chunks (a loop over CHUNK problems at a time) this compiles the
    single-chunk program instead; osqp's figure is one pass of its ADMM loop either way."""
    batch = int(problems.cbf_h.shape[0])
    if solver.name == "exact" and batch > exact.CHUNK:
        one_chunk = jax.tree_util.tree_map(lambda x: x[:exact.CHUNK], problems)
        compiled = jax.jit(_batched_solver(solver)).lower(one_chunk).compile()
        batch = exact.CHUNK
    return _flops(compiled, batch)


def time_solver(solver: SolverConfig, problems, repeats: int) -> dict[str, Any]:
    """Compile, warm up and time one batched solve. Returns the result dict (no names)."""
    batch = int(problems.cbf_h.shape[0])
    start = time.perf_counter()
    compiled = jax.jit(_batched_solver(solver)).lower(problems).compile()
    compile_s = time.perf_counter() - start

    timing, solution = _time_compiled(compiled, (problems,), repeats)
    best, best_cpu = timing["seconds_per_call"], timing["cpu_seconds_per_call"]
    status = np.asarray(solution.status)
    return {
        "qps_per_s": batch / best,
        "seconds_per_call": best,
        # This process's CPU seconds per call: with c cores free it can reach c x the
        # wall time; much less means the solver ran single-threaded or was crowded out.
        "cpu_seconds_per_call": best_cpu,
        "compile_s": compile_s,
        "flops_per_qp": _flops_per_qp(solver, problems, compiled),
        "status_counts": {name: int(np.sum(status == code))
                          for code, name in enumerate(qp.STATUS_NAMES)},
        "u": np.asarray(solution.u),
        "status": status,
    }


def _machine() -> dict[str, Any]:
    device = jax.devices()[0]
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    info = {
        "cpu_count": os.cpu_count(),
        "cpu": cpu,
        "jax_backend": jax.default_backend(),
        "device": device.device_kind,
        "jax_version": jax.__version__,
        "python": platform.python_version(),
    }
    if hasattr(os, "getloadavg"):
        # Timings on a shared machine are only as good as its idle share.
        info["load_average_1min_at_start"] = round(os.getloadavg()[0], 2)
    return info


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _write_json(path: str | None, report: dict[str, Any]) -> None:
    if path is not None:
        Path(path).write_text(json.dumps(report, indent=2) + "\n")


def _aot(fn: Callable, args: tuple, **static) -> tuple[Any, float]:
    """(executable, compile seconds) of ``jax.jit(fn)`` for `args`; keyword arguments are
    static. Lowering and compiling are timed together; call the executable with `args`."""
    start = time.perf_counter()
    compiled = jax.jit(fn, static_argnames=tuple(static)).lower(*args, **static).compile()
    return compiled, time.perf_counter() - start


def _time_compiled(compiled: Callable, args: tuple, repeats: int,
                   min_repeat_s: float = MIN_REPEAT_S) -> tuple[dict[str, float], Any]:
    """Warm-up call, then the best of `repeats` timed repeats (each at least min_repeat_s,
    several calls if one is shorter), all with block_until_ready. Returns (timing, the
    warm-up call's output)."""
    start = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    first_s = time.perf_counter() - start
    calls = max(1, math.ceil(min_repeat_s / max(first_s, 1e-9)))
    best, best_cpu = math.inf, math.inf
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        for _ in range(calls):
            last = compiled(*args)
        jax.block_until_ready(last)
        best = min(best, (time.perf_counter() - start) / calls)
        best_cpu = min(best_cpu, (time.process_time() - start_cpu) / calls)
    return {"seconds_per_call": best, "cpu_seconds_per_call": best_cpu,
            "first_call_s": first_s}, out


def cost_figures(compiled) -> dict[str, float]:
    """XLA's cost analysis of an executable (flops, transcendentals, bytes accessed) and
    the number of instructions in its optimised HLO. cost_analysis() is a dict on recent
    jax and a list of dicts (one per computation) on older ones: the lists are summed."""
    analysis = compiled.cost_analysis()
    if analysis is None:
        analysis = []
    if isinstance(analysis, dict):
        analysis = [analysis]
    out = {}
    for key, name in (("flops", "flops"), ("transcendentals", "transcendentals"),
                      ("bytes accessed", "bytes_accessed")):
        out[name] = float(sum(float(a.get(key, 0.0)) for a in analysis))
    out["hlo_ops"] = float(hlo_op_count(compiled.as_text()))
    return out


def hlo_op_count(hlo_text: str) -> int:
    """Instructions in an HLO module's text (one ``name = op(...)`` line each)."""
    return sum(1 for line in hlo_text.splitlines() if " = " in line)


def _rss_peak_bytes() -> int | None:
    """This process's peak resident set size so far (ru_maxrss), in bytes."""
    try:
        import resource
    except ImportError:  # not on this platform
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)  # macOS: bytes; Linux: KiB


# --- the qp subcommand ---------------------------------------------------------------

def _batch_list(text: str, flag: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise InputError(
            f"{flag} must be comma-separated positive integers, got '{text}'") from None
    if not values or min(values) < 1:
        raise InputError(f"{flag} must be comma-separated positive integers, got '{text}'")
    return values


def add_qp_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", default=None, metavar="PATH", help="write results here")
    parser.add_argument("--batches", default=",".join(map(str, QP_BATCHES)),
                        help="batch sizes for every solver (default: %(default)s)")
    parser.add_argument("--osqp-batches", default=",".join(map(str, OSQP_BATCHES)),
                        help="the batch sizes at which osqp runs too; osqp is slow under "
                             "vmap, so the larger ones are skipped (default: %(default)s)")
    parser.add_argument("--osqp-tol", type=float, default=SolverConfig.tol,
                        help="osqp tolerance (default: %(default)s, the solver's default)")
    parser.add_argument("--osqp-maxiter", type=int, default=SolverConfig.maxiter,
                        help="osqp iteration cap (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="timed repeats per measurement; the best is kept (default: 3)")
    parser.add_argument("--seed", type=int, default=0, help="instance seed (default: 0)")


def _check_qp_args(args: argparse.Namespace) -> tuple[tuple[int, ...], tuple[int, ...]]:
    batches = _batch_list(args.batches, "--batches")
    osqp_batches = tuple(b for b in _batch_list(args.osqp_batches, "--osqp-batches")
                         if b in batches)
    if args.repeats < 1:
        raise InputError(f"--repeats must be >= 1, got {args.repeats}")
    if not (math.isfinite(args.osqp_tol) and args.osqp_tol > 0):
        raise InputError(f"--osqp-tol must be a positive number, got {args.osqp_tol}")
    if args.osqp_maxiter < 1:
        raise InputError(f"--osqp-maxiter must be >= 1, got {args.osqp_maxiter}")
    _check_json(args)
    return batches, osqp_batches


def _check_json(args: argparse.Namespace) -> None:
    if args.json is not None and not Path(args.json).parent.exists():
        raise InputError(f"--json: directory of '{args.json}' does not exist")


def bench_qp(batches, osqp_batches, osqp_tol: float, osqp_maxiter: int, repeats: int,
             seed: int) -> dict[str, Any]:
    """The qp benchmark's report (without machine info)."""
    solvers = {
        "exact": SolverConfig(name="exact"),
        "osqp": SolverConfig(name="osqp", tol=osqp_tol, maxiter=osqp_maxiter),
    }
    all_problems = realistic_problems(jax.random.PRNGKey(seed), max(batches))
    results, skipped, exact_u = [], [], {}
    for batch in batches:
        problems = jax.tree_util.tree_map(lambda x, b=batch: x[:b], all_problems)
        for name, solver in solvers.items():
            if name == "osqp" and batch not in osqp_batches:
                skipped.append({"solver": name, "batch": batch,
                                "reason": "not in --osqp-batches (too slow under vmap)"})
                continue
            _progress(f"qp: timing {name} at batch {batch} ...")
            r = time_solver(solver, problems, repeats)
            u, status = r.pop("u"), r.pop("status")
            entry = {"solver": name, "batch": batch, **r}
            if name == "exact":
                exact_u[batch] = (u, status)
            else:
                # Sanity check that both solved the same problems to the same answer.
                u_ex, s_ex = exact_u[batch]
                both = (status == qp.SOLVED) & (s_ex == qp.SOLVED)
                entry["max_abs_du_vs_exact"] = (float(np.max(np.abs(u - u_ex)[both]))
                                                if both.any() else None)
            results.append(entry)

    rate = {(r["solver"], r["batch"]): r["qps_per_s"] for r in results}
    ratios = {str(b): rate[("exact", b)] / rate[("osqp", b)]
              for b in batches if ("osqp", b) in rate and ("exact", b) in rate}
    return {
        "benchmark": "qp",
        "instances": {"num_agents": NUM_AGENTS, "num_obstacles": NUM_OBSTACLES,
                      "cbf_rows": NUM_AGENTS + NUM_OBSTACLES, "dtype": "float32",
                      "seed": seed},
        "osqp_config": {"tol": osqp_tol, "maxiter": osqp_maxiter},
        "results": results,
        "ratios": {"exact_vs_osqp": ratios},
        "skipped": skipped,
    }


def run_qp(args: argparse.Namespace) -> int:
    batches, osqp_batches = _check_qp_args(args)
    machine = _machine()
    report = bench_qp(batches, osqp_batches, args.osqp_tol, args.osqp_maxiter, args.repeats,
                      args.seed)
    report["machine"] = machine
    print(_qp_table(report))
    _write_json(args.json, report)
    return 0


def _qp_table(report: dict[str, Any]) -> str:
    lines = [f"{'solver':<7}{'batch':>7}{'QPs/s':>14}{'s/call':>11}{'cpu/wall':>9}"
             f"{'compile s':>11}{'flops/QP':>11}  statuses (solved/infeasible/unconverged)"]
    for r in report["results"]:
        counts = "/".join(str(v) for v in r["status_counts"].values())
        flops = "-" if r["flops_per_qp"] is None else f"{r['flops_per_qp']:.4g}"
        extra = ""
        if r.get("max_abs_du_vs_exact") is not None:
            extra = f"  max|du| vs exact {r['max_abs_du_vs_exact']:.1e}"
        lines.append(f"{r['solver']:<7}{r['batch']:>7}{r['qps_per_s']:>14,.0f}"
                     f"{r['seconds_per_call']:>11.3g}"
                     f"{r['cpu_seconds_per_call'] / r['seconds_per_call']:>9.2f}"
                     f"{r['compile_s']:>11.2f}{flops:>11}  "
                     f"{counts}{extra}")
    ratios = report["ratios"]["exact_vs_osqp"]
    if ratios:
        lines.append("exact / osqp QPs/s: " + ", ".join(
            f"batch {b}: {r:,.0f}x" for b, r in ratios.items()))
    for s in report["skipped"]:
        lines.append(f"skipped: {s['solver']} at batch {s['batch']} ({s['reason']})")
    lines.append("flops/QP: XLA cost analysis; for osqp one pass of its ADMM loop (XLA counts "
                 "a while loop's body once), so a lower bound.")
    if "machine" in report:
        lines.append(_machine_line(report["machine"]))
    return "\n".join(lines)


def _machine_line(m: dict[str, Any]) -> str:
    return (f"machine: {m['cpu_count']} x {m['cpu']}, jax {m['jax_version']} "
            f"({m['jax_backend']}, {m['device']}), load average at start "
            f"{m.get('load_average_1min_at_start', '?')}")


# --- shared by env, train and all ------------------------------------------------------

def _real_agents(params: env.EnvParams) -> int:
    return int(np.sum(np.asarray(params.agent_mask)))


def _env_params(scenario: Scenario, solver: SolverConfig) -> env.EnvParams:
    return env.make_env_params(scenario, ControllerConfig(solver=solver))


def _status_shares(status) -> dict[str, float]:
    status = np.asarray(status)
    return {name: float(np.mean(status == code)) for code, name in enumerate(qp.STATUS_NAMES)}


def _episode_keys(seed: int, num_envs: int) -> jax.Array:
    return jax.random.split(jax.random.PRNGKey(seed), num_envs)


# --- reference: the plain NumPy/Python loop ------------------------------------------

# The reference loop's QP packages; the first is the reference of the ratios (the way
# research code usually solves them: a cvxpy problem per agent per step), the others are
# reported beside it (Clarabel called directly, without a modelling layer, is ~25x faster).
REFERENCE_BACKENDS = ("cvxpy", "clarabel")

def bench_reference(scenario: Scenario, num_steps: int, repeats: int, seed: int = 0
                    ) -> dict[str, Any]:
    """The research-code loop (:mod:`jcbf.bench.reference`: NumPy + one QP solve per agent per
    step, with each of REFERENCE_BACKENDS) on environment 0 of the env bench's episodes,
    timed in this process, and its controls checked against the JAX environment's (exact
    solver) on the same steps.

    Also times the jitted JAX rollout of the same single episode (E = 1), so the ratio at
    equal work is in the report next to the ratios at the best batch.
    """
    from jcbf.bench import reference
    params = _env_params(scenario, SolverConfig(name="exact"))
    n = _real_agents(params)
    key = _episode_keys(seed, 1)[0]
    theta = jnp.asarray(FIXED_THETA, jnp.float32)
    policy_fn = rollout.FixedCBF(theta)
    compiled, compile_s = _aot(rollout.rollout, (key, params, policy_fn), num_steps=num_steps)
    jax_timing, traj = _time_compiled(compiled, (key, params, policy_fn), repeats)
    traj = jax.device_get(traj)
    m = int(np.sum(np.asarray(params.obstacle_mask)))
    c = ControllerConfig()
    episode = dict(
        positions=np.asarray(traj.positions[0, :n], np.float64),
        goals=np.asarray(traj.goals[:n], np.float64),
        obstacles=np.asarray(traj.obstacles[:m], np.float64),
        agent_radii=np.asarray(params.agent_radii[:n], np.float64),
        obstacle_radii=np.asarray(params.obstacle_radii[:m], np.float64),
        cbf_params=np.asarray(FIXED_THETA, np.float64), num_steps=num_steps,
        dt=c.dt, u_max=c.u_max, sigma=c.sigma, xi=c.xi, eps=c.eps, goal_tol=c.goal_tol,
        max_steps=scenario.max_steps,
    )
    jax_controls = np.asarray(traj.controls[:, :n], np.float64)
    jax_solved = np.asarray(traj.status[:, :n]) == qp.SOLVED
    agent_steps = num_steps * n
    jax_rate = agent_steps / jax_timing["seconds_per_call"]
    backends = {}
    for backend in REFERENCE_BACKENDS:
        run = dict(episode, backend=backend)
        reference.run_episode(**{**run, "num_steps": 1})  # warm-up: imports, first solve
        best = math.inf
        for _ in range(repeats):
            start = time.perf_counter()
            controls, solved, _ = reference.run_episode(**run)
            best = min(best, time.perf_counter() - start)
        # The same QPs at env.step's own states (open loop): the closed-loop figure also
        # holds the float32-vs-float64 drift of the two episodes.
        open_loop = 0.0
        for t in range(num_steps):
            velocities = jax_controls[t - 1] if t else np.zeros((n, 2))
            u, _ = reference.controls(
                np.asarray(traj.positions[t, :n], np.float64), velocities, episode["goals"],
                np.asarray(traj.reached[t, :n]), episode["agent_radii"], episode["obstacles"],
                episode["obstacle_radii"], episode["cbf_params"], sigma=c.sigma, eps=c.eps,
                u_max=c.u_max, xi=c.xi, backend=backend)
            open_loop = max(open_loop, float(np.max(np.abs(u - jax_controls[t]))))
        backends[backend] = {
            "seconds_per_call": best, "agent_steps_per_s": agent_steps / best,
            "max_abs_du_vs_env_step": float(np.max(np.abs(controls - jax_controls))),
            "max_abs_du_vs_env_step_open_loop": open_loop,
            "solved_status_agrees": bool(np.array_equal(solved, jax_solved)),
            "jax_same_episode_vs_reference": jax_rate * best / agent_steps,
        }
    primary = backends[REFERENCE_BACKENDS[0]]
    return {
        "solver": f"{REFERENCE_BACKENDS[0]} (one QP per agent per step, NumPy/Python loop); "
                  f"also {', '.join(REFERENCE_BACKENDS[1:])} called directly",
        "envs": 1, "steps": num_steps, "agents": n, "agent_steps_per_call": agent_steps,
        **primary, "backends": backends,
        "jax_same_episode": {"agent_steps_per_s": jax_rate, "compile_s": compile_s,
                             **jax_timing},
    }


# --- env: fixed-CBF and policy-driven rollouts ---------------------------------------

def bench_fixed_rollout(params: env.EnvParams, num_envs: int, num_steps: int, repeats: int,
                        seed: int = 0) -> dict[str, Any]:
    """agent-steps/s of :func:`jcbf.rollout.fixed_cbf_rollouts` (one parameter set,
    num_envs seeds), after a warm-up; compile time apart."""
    keys = _episode_keys(seed, num_envs)
    theta = jnp.asarray([FIXED_THETA], jnp.float32)
    args = (keys, params, theta)
    compiled, compile_s = _aot(rollout.fixed_cbf_rollouts, args, num_steps=num_steps)
    timing, (traj, _) = _time_compiled(compiled, args, repeats)
    return _rollout_row("fixed_cbf", params, num_envs, num_steps, timing, compile_s,
                        traj.status)


def bench_policy_rollout(params: env.EnvParams, policy_config: PolicyConfig, num_envs: int,
                         num_steps: int, repeats: int, seed: int = 0) -> dict[str, Any]:
    """agent-steps/s of rollouts driven by the GNN policy (inference only: env + graph +
    GNN + QP; :class:`jcbf.policies.OnlineCBF` with freshly initialised parameters, its mean
    action), as :mod:`jcbf.evaluate` runs them."""
    from jcbf import evaluate
    net_params = policy.init(jax.random.PRNGKey(seed + 1), params, policy_config)
    online = policy.OnlineCBF(net_params=net_params, env_params=params, config=policy_config,
                              deterministic=True)
    keys = _episode_keys(seed, num_envs)
    args = (keys, params, online)
    compiled, compile_s = _aot(evaluate._policy_rollouts, args, num_steps=num_steps)
    timing, (traj, _) = _time_compiled(compiled, args, repeats)
    return _rollout_row("policy", params, num_envs, num_steps, timing, compile_s, traj.status)


def _rollout_row(kind, params, num_envs, num_steps, timing, compile_s, status):
    agent_steps = num_envs * num_steps * _real_agents(params)
    return {"kind": kind, "solver": params.solver.name, "envs": num_envs, "steps": num_steps,
            "agents": _real_agents(params), "agent_steps_per_call": agent_steps,
            "agent_steps_per_s": agent_steps / timing["seconds_per_call"], **timing,
            "compile_s": compile_s, "status_shares": _status_shares(status)}


def bench_env(scenario: Scenario, batches, steps: int, osqp_batches, osqp_steps: int,
              policy_batches, policy_config: PolicyConfig, repeats: int, seed: int = 0
              ) -> dict[str, Any]:
    """Rows for fixed-CBF rollouts (exact at `batches`, osqp at `osqp_batches`) and for
    policy-driven rollouts (exact at `policy_batches`)."""
    rows, skipped = [], []
    exact = _env_params(scenario, SolverConfig(name="exact"))
    osqp = _env_params(scenario, SolverConfig(name="osqp"))
    for e in batches:
        _progress(f"env: fixed-CBF rollouts, exact, E = {e} x {steps} steps ...")
        rows.append(bench_fixed_rollout(exact, e, steps, repeats, seed))
        if e in osqp_batches:
            _progress(f"env: fixed-CBF rollouts, osqp, E = {e} x {osqp_steps} steps ...")
            # osqp is ~1000x slower: one timed repeat of a few steps.
            rows.append(bench_fixed_rollout(osqp, e, osqp_steps, 1, seed))
        else:
            skipped.append({"kind": "fixed_cbf", "solver": "osqp", "envs": e,
                            "reason": "not in --osqp-envs (osqp is ~1000x slower)"})
    for e in policy_batches:
        _progress(f"env: policy rollouts (GNN), exact, E = {e} x {steps} steps ...")
        rows.append(bench_policy_rollout(exact, policy_config, e, steps, repeats, seed))
    rate = {(r["kind"], r["solver"], r["envs"]): r["agent_steps_per_s"] for r in rows}
    exact_vs_osqp = {str(e): rate[("fixed_cbf", "exact", e)] / rate[("fixed_cbf", "osqp", e)]
                     for e in batches if ("fixed_cbf", "osqp", e) in rate}
    return {
        "scenario": scenario.name, "cbf_params_fixed": list(FIXED_THETA),
        "policy_config": to_jsonable(policy_config),
        "rows": rows, "skipped": skipped,
        "exact_vs_osqp_agent_steps": exact_vs_osqp,
    }


# --- train: full PPO updates, their profile, memory ------------------------------------

def _train_runner(params, ppo_config: PPOConfig, policy_config: PolicyConfig, seed: int):
    runner = ppo.init_runner(jax.random.PRNGKey(seed), params, ppo_config, policy_config)
    return ppo.shard_runner(runner, ppo.env_mesh())  # as jcbf.train places it


def bench_train_update(params, ppo_config: PPOConfig, policy_config: PolicyConfig,
                       repeats: int, seed: int = 0):
    """agent-steps/s through full PPO updates (:func:`jcbf.train.ppo.compile_update`'s
    executable), the update's XLA memory analysis and the process's peak RSS after it.
    Returns (row, runner, seconds per update)."""
    runner = _train_runner(params, ppo_config, policy_config, seed)
    executable, compile_s = ppo.compile_update(runner, params, ppo_config, policy_config)
    timing, _ = _time_compiled(executable, (runner, params), repeats, min_repeat_s=0.0)
    agent_steps = ppo_config.num_envs * ppo_config.num_steps * _real_agents(params)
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
           "agents": _real_agents(params), "agent_steps_per_update": agent_steps,
           "agent_steps_per_s": agent_steps / timing["seconds_per_call"],
           "env_steps_per_s": agent_steps / _real_agents(params) / timing["seconds_per_call"],
           **timing, "compile_s": compile_s, "memory": memory,
           "process_peak_rss_bytes": _rss_peak_bytes()}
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

    * rollout = ``ppo._rollout`` alone; ppo = update - rollout (GAE, the last value pass,
      epochs x minibatches of loss + grad + Adam);
    * qp = the rollout's T batched solves of [E, N] problems, alone;
    * gnn = the rollout's T policy forward passes (+ sample, log-prob), alone;
    * env = the T vmapped env.step calls with the stored parameters, minus qp;
    * rollout_other = rollout - gnn - env.step (auto-reset, episode statistics, the scan's
      buffers).

    Pieces compiled apart fuse differently from the whole, so the parts need not add up
    exactly; rollout_other absorbs the difference and can come out slightly negative.
    """
    rollout_c, _ = _aot(ppo._rollout, (runner, params), ppo_config=ppo_config,
                        policy_config=policy_config)
    rollout_t, (_, transitions, _) = _time_compiled(rollout_c, (runner, params), repeats, 0.0)
    states = transitions.state
    theta = jax.jit(policy.to_cbf_params)(transitions.z)
    problems = jax.jit(_problems_of)(states, theta, params)
    qp_c, _ = _aot(_qp_piece, (problems, params))
    qp_t, _ = _time_compiled(qp_c, (problems, params), repeats, 0.0)
    gnn_args = (runner.net_params, states, jax.random.PRNGKey(0), params)
    gnn_c, _ = _aot(_gnn_piece, gnn_args, policy_config=policy_config)
    gnn_t, _ = _time_compiled(gnn_c, gnn_args, repeats, 0.0)
    step_c, _ = _aot(_step_piece, (states, theta, params))
    step_t, _ = _time_compiled(step_c, (states, theta, params), repeats, 0.0)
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


PROFILE_METHOD = (
    "estimate by subtraction from separately-jitted pieces at the update's shapes, run on "
    "the rollout's own states: qp = T scanned batched solves of the [E, N] problems; gnn = "
    "T scanned policy forward passes (+ sample, log-prob) on [E] states; env = T scanned "
    "vmapped env.step calls minus qp; rollout_other = ppo._rollout - gnn - env.step "
    "(auto-reset, episode statistics, buffers); ppo = whole update - ppo._rollout (GAE, "
    "last value, epochs x minibatches of loss + grad + Adam). Best of repeats each.")


def bench_train(scenario: Scenario, configs, policy_config: PolicyConfig, repeats: int,
                profile: bool = True, seed: int = 0) -> dict[str, Any]:
    """Train rows (one per PPOConfig), the profile of the first config's update, and the
    memory figures of the first config (the default PPOConfig unless told otherwise)."""
    params = _env_params(scenario, SolverConfig(name="exact"))
    rows, prof = [], None
    for i, config in enumerate(configs):
        _progress(f"train: PPO update, {config.num_envs} envs x {config.num_steps} steps "
                  f"(compiling) ...")
        row, runner, update_s = bench_train_update(params, config, policy_config, repeats,
                                                   seed)
        rows.append(row)
        if i == 0 and profile:
            _progress("train: profile of the update (QP / GNN / env / PPO) ...")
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


# --- ratios ---------------------------------------------------------------------------

def _ratios(reference: dict | None, env_report: dict | None, train_report: dict | None,
            qp_report: dict | None) -> dict[str, Any]:
    ratios: dict[str, Any] = {}
    ref = None if reference is None else reference["agent_steps_per_s"]
    if env_report is not None:
        policy_rows = [r for r in env_report["rows"] if r["kind"] == "policy"]
        if policy_rows and ref:
            best = max(policy_rows, key=lambda r: r["agent_steps_per_s"])
            ratios["rollout_vs_reference"] = {
                "value": best["agent_steps_per_s"] / ref, "envs": best["envs"],
                "target": ROLLOUT_TARGET,
                "definition": "policy-rollout agent-steps/s at the best E / the reference "
                              "loop's agent-steps/s"}
        fixed_rows = [r for r in env_report["rows"]
                      if r["kind"] == "fixed_cbf" and r["solver"] == "exact"]
        if fixed_rows and ref:
            best = max(fixed_rows, key=lambda r: r["agent_steps_per_s"])
            ratios["fixed_rollout_vs_reference"] = {
                "value": best["agent_steps_per_s"] / ref, "envs": best["envs"]}
    if train_report is not None and ref:
        best = max(train_report["rows"], key=lambda r: r["agent_steps_per_s"])
        ratios["train_vs_reference"] = {
            "value": best["agent_steps_per_s"] / ref, "num_envs": best["num_envs"],
            "default_config_value": train_report["rows"][0]["agent_steps_per_s"] / ref,
            "target": TRAIN_TARGET,
            "definition": "agent-steps/s through full PPO updates (rollout + GAE + epochs) "
                          "at the best measured num_envs / the reference loop's"}
    if reference is not None:
        ratios["same_episode_vs_reference"] = reference["jax_same_episode_vs_reference"]
        # The same ratios against each other reference backend (Clarabel without cvxpy).
        for backend, row in reference.get("backends", {}).items():
            if backend == REFERENCE_BACKENDS[0]:
                continue
            scale = ref / row["agent_steps_per_s"]
            for name in ("rollout_vs_reference", "train_vs_reference"):
                if name in ratios:
                    ratios[f"{name}_{backend}"] = ratios[name]["value"] * scale
    # exact vs osqp: the qp bench at batch 4096 if it ran there, else the largest batch
    # where both ran (qp bench first, then the env bench's rollouts).
    candidates = []
    if qp_report is not None:
        candidates += [(int(b), v, "qp bench (QPs/s)")
                       for b, v in qp_report["ratios"]["exact_vs_osqp"].items()]
    if env_report is not None:
        candidates += [(int(e) * env_report["rows"][0]["agents"], v,
                        "env bench (agent-steps/s of fixed-CBF rollouts; batch = E x agents)")
                       for e, v in env_report["exact_vs_osqp_agent_steps"].items()]
    if candidates:
        # Batch 4096 if measured (qp bench first), else the largest batch (qp bench on ties).
        order = {c: i for i, c in enumerate(candidates)}
        batch, value, source = max(candidates,
                                   key=lambda c: (c[0] == 4096, c[0], -order[c]))
        ratios["exact_vs_osqp"] = {"value": value, "batch": batch, "source": source}
    return ratios


# --- gates: deterministic figures for CI ------------------------------------------------

BASELINE_PATH = Path(__file__).resolve().parents[1] / "tests" / "data" / "perf_baseline.json"
REFRESH_COMMAND = "python -m jcbf.bench gates --update-baseline  (or: make perf-baseline)"
# Relative tolerance of every gated figure. On one jax/jaxlib version the figures are
# deterministic (identical on every run), so the band never flakes; 10% lets harmless
# refactors and small XLA fusion changes through (bytes accessed and the op count follow
# fusion decisions), while the regressions worth catching (an extra solve or forward pass,
# a float64 leak, a bigger batch, a lost fusion) move them by more.
GATE_TOLERANCE = 0.10
GATE_FIGURES = ("flops", "transcendentals", "bytes_accessed", "hlo_ops")
GATE_ENVS = 8
GATE_QP_BATCH = 256
GATE_PPO = PPOConfig(num_envs=4, num_steps=8, epochs=2, minibatches=2)
GATE_POLICY = PolicyConfig(hidden=16)
GATE_ROLLOUT_ENVS = 2
GATE_ROLLOUT_STEPS = 5
GATE_SHAPES = {
    "env_step": f"jax.vmap(env.step) over {GATE_ENVS} poc environments (4 agents, 4 "
                "obstacles), exact solver, fixed CBF parameters",
    "qp_batch": f"the exact solver on {GATE_QP_BATCH} realistic problems (K = 12 CBF rows)",
    "ppo_update": f"ppo.update on poc, PPOConfig(num_envs={GATE_PPO.num_envs}, "
                  f"num_steps={GATE_PPO.num_steps}, epochs={GATE_PPO.epochs}, "
                  f"minibatches={GATE_PPO.minibatches}), PolicyConfig(hidden="
                  f"{GATE_POLICY.hidden})",
}


def _gate_env_params() -> env.EnvParams:
    return _env_params(scenarios.poc(), SolverConfig(name="exact"))


def gate_train_runner():
    """(runner, env_params) of the gated PPO update (sharded as jcbf.train does)."""
    params = _gate_env_params()
    return _train_runner(params, GATE_PPO, GATE_POLICY, 0), params


def gate_figures(programs=tuple(GATE_SHAPES)) -> dict[str, dict[str, float]]:
    """The deterministic figures of the gated programs (all by default): XLA cost analysis
    and HLO size, from ``jax.jit(f).lower(...).compile()`` on fixed shapes."""
    params = _gate_env_params()
    out = {}
    if "env_step" in programs:
        keys = _episode_keys(0, GATE_ENVS)
        states = jax.eval_shape(lambda k: jax.vmap(env.reset, in_axes=(0, None))(k, params),
                                keys)
        theta = jax.ShapeDtypeStruct((GATE_ENVS, params.num_agents, 4), jnp.float32)
        step = jax.vmap(env.step, in_axes=(0, 0, None))
        out["env_step"] = cost_figures(_aot(step, (states, theta, params))[0])
    if "qp_batch" in programs:
        problems = jax.eval_shape(lambda k: realistic_problems(k, GATE_QP_BATCH),
                                  jax.random.PRNGKey(0))
        solve = _batched_solver(SolverConfig(name="exact"))
        out["qp_batch"] = cost_figures(_aot(solve, (problems,))[0])
    if "ppo_update" in programs:
        runner, params = gate_train_runner()
        update, _ = ppo.compile_update(runner, params, GATE_PPO, GATE_POLICY)
        out["ppo_update"] = cost_figures(update)
    return out


def compare_to_baseline(name: str, figures: dict[str, float], baseline: dict[str, Any],
                        tolerance: float | None = None) -> list[str]:
    """One line per gated figure of `name` that moved beyond the tolerance (or is new)."""
    tolerance = baseline.get("tolerance", GATE_TOLERANCE) if tolerance is None else tolerance
    base = baseline["figures"].get(name)
    versions = (f"baseline: jax {baseline.get('jax_version')} on {baseline.get('backend')}; "
                f"now: jax {jax.__version__} on {jax.default_backend()}")
    if base is None:
        return [f"{name}: not in the baseline ({versions})"]
    problems = []
    for figure in GATE_FIGURES:
        old, new = base.get(figure), figures.get(figure)
        if old is None or new is None:
            problems.append(f"{name}.{figure}: missing (baseline {old}, now {new})")
            continue
        change = (new - old) / max(abs(old), 1.0)
        if abs(change) > tolerance:
            problems.append(
                f"{name}.{figure} changed by {change:+.1%} (baseline {old:,.0f}, now "
                f"{new:,.0f}; tolerance {tolerance:.0%}; {versions})")
    return problems


REFRESH_ADVICE = (f"If the change is intended, refresh the baseline with `{REFRESH_COMMAND}` "
                  "and commit tests/data/perf_baseline.json, so that the diff shows in review.")


def gate_failure_message(problems: list[str]) -> str:
    return "\n".join(problems + [REFRESH_ADVICE])


def baseline_document(figures: dict[str, dict[str, float]]) -> dict[str, Any]:
    import jaxlib

    return {
        "note": "Deterministic cost figures of the gated programs (tests/test_perf_gates.py). "
                f"Refresh when a change is intended: {REFRESH_COMMAND}",
        "jax_version": jax.__version__,
        "jaxlib_version": getattr(jaxlib, "__version__", None),
        "backend": jax.default_backend(),
        "machine_arch": platform.machine(),
        "tolerance": GATE_TOLERANCE,
        "shapes": GATE_SHAPES,
        "figures": figures,
    }


_COMPILES = {"count": 0}
_LISTENING = {"on": False}


def _on_event(event: str, duration: float, **kwargs) -> None:
    del duration, kwargs
    if event == BACKEND_COMPILE_EVENT:
        _COMPILES["count"] += 1


@contextlib.contextmanager
def count_compiles():
    """Counts XLA backend compilations in the block: ``with count_compiles() as c: ...``,
    then ``c["count"]`` (jax.monitoring's backend-compile events)."""
    if not _LISTENING["on"]:
        jax.monitoring.register_event_duration_secs_listener(_on_event)
        _LISTENING["on"] = True
    result = {"count": 0}
    start = _COMPILES["count"]
    try:
        yield result
    finally:
        result["count"] = _COMPILES["count"] - start


def _two_calls(fn: Callable, first_args: Callable, second_args: Callable, cache_size=None):
    """Call fn(*first_args()) then fn(*second_args()) (new values, same shapes); the
    compilations and jit-cache growth of each call."""
    args = first_args()
    size0 = cache_size() if cache_size else None
    with count_compiles() as first:
        out = jax.block_until_ready(fn(*args))
    size1 = cache_size() if cache_size else None
    args = second_args(out)
    with count_compiles() as second:
        jax.block_until_ready(fn(*args))
    size2 = cache_size() if cache_size else None
    result = {"first_call_compiles": first["count"], "second_call_compiles": second["count"]}
    if cache_size:
        result.update(cache_size_before=size0, cache_size_after_first=size1,
                      cache_size_after_second=size2)
    return result


def compile_checks() -> dict[str, dict[str, Any]]:
    """Does a second call recompile? For the module-level jitted env rollout
    (rollout.compiled_fixed_cbf_rollouts) and policy rollout
    (evaluate.compiled_policy_rollouts): second calls with new values of the same shapes
    must compile nothing and leave the jit cache as it was. For the train update (the AOT
    executable of ppo.compile_update, as jcbf.train runs it): the runner it returns must
    have the input's types (shape, dtype, weak type; an equivalent sharding), and feeding
    it back must compile nothing."""
    from jcbf import evaluate
    params = _gate_env_params()
    n, steps = GATE_ROLLOUT_ENVS, GATE_ROLLOUT_STEPS
    out = {}
    fixed = rollout.compiled_fixed_cbf_rollouts
    out["env_rollout"] = _two_calls(
        lambda k, t: fixed(k, params, t, num_steps=steps),
        lambda: (_episode_keys(0, n), jnp.asarray([FIXED_THETA], jnp.float32)),
        lambda _: (_episode_keys(1, n), jnp.asarray([[2.0, 0.5, 1.2, 1.8]], jnp.float32)),
        fixed._cache_size)

    def online(seed):
        net = policy.init(jax.random.PRNGKey(seed), params, GATE_POLICY)
        return policy.OnlineCBF(net_params=net, env_params=params, config=GATE_POLICY)

    pol = evaluate.compiled_policy_rollouts
    out["policy_rollout"] = _two_calls(
        lambda k, o: pol(k, params, o, num_steps=steps),
        lambda: (_episode_keys(0, n), online(0)),
        lambda _: (_episode_keys(1, n), online(1)),
        pol._cache_size)

    runner, params = gate_train_runner()
    update, _ = ppo.compile_update(runner, params, GATE_PPO, GATE_POLICY)
    result = _two_calls(update, lambda: (runner, params), lambda o: (o[0], params))
    next_runner = update(runner, params)[0]
    types = lambda tree: [(x.shape, x.dtype, getattr(x, "weak_type", False))
                          for x in jax.tree.leaves(tree)]
    result["runner_types_preserved"] = (
        jax.tree.structure(next_runner) == jax.tree.structure(runner)
        and types(next_runner) == types(runner)
        and all(a.sharding.is_equivalent_to(b.sharding, a.ndim)
                for a, b in zip(jax.tree.leaves(runner), jax.tree.leaves(next_runner),
                                strict=True)))
    # Informational: compile_update keys its cache on the sharding objects, and on one
    # device the update returns the env axis as P() (equivalent to P("env") there), so a
    # compile_update call with the returned runner misses the cache. jcbf.train calls the
    # executable directly, which accepts it without compiling (checked above).
    _, again_s = ppo.compile_update(next_runner, params, GATE_PPO, GATE_POLICY)
    result["compile_update_cache_hit_for_returned_runner"] = again_s == 0.0
    out["train_update"] = result
    return out


def compile_check_problems(checks: dict[str, dict[str, Any]]) -> list[str]:
    problems = []
    for name, c in checks.items():
        if c["second_call_compiles"]:
            problems.append(f"{name}: the second call compiled {c['second_call_compiles']} "
                            "program(s); it must reuse the first call's")
        if c.get("cache_size_after_second") != c.get("cache_size_after_first"):
            problems.append(f"{name}: the jit cache grew on the second call "
                            f"({c['cache_size_after_first']} -> {c['cache_size_after_second']})")
        if c.get("runner_types_preserved") is False:
            problems.append(f"{name}: the update returns a runner whose types differ from its "
                            "input's (a shape, dtype or weak type changed, or a sharding "
                            "that is not equivalent)")
    return problems


def add_gates_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--update-baseline", action="store_true",
                        help="rewrite the baseline file with this machine's figures")
    parser.add_argument("--baseline", default=str(BASELINE_PATH), metavar="PATH",
                        help="baseline file (default: tests/data/perf_baseline.json)")
    parser.add_argument("--json", default=None, metavar="PATH", help="write results here")


def run_gates(args: argparse.Namespace) -> int:
    _check_json(args)
    baseline_path = Path(args.baseline)
    if args.update_baseline and not baseline_path.parent.exists():
        raise InputError(f"--baseline: directory of '{baseline_path}' does not exist")
    if not args.update_baseline and not baseline_path.exists():
        raise InputError(f"--baseline: '{baseline_path}' does not exist; create it with "
                         f"{REFRESH_COMMAND}")
    _progress("gates: compiling the gated programs ...")
    figures = gate_figures()
    _progress("gates: compile-count checks ...")
    checks = compile_checks()
    problems = compile_check_problems(checks)
    if args.update_baseline:
        baseline = baseline_document(figures)
        baseline_path.write_text(json.dumps(baseline, indent=2, sort_keys=True) + "\n")
        print(f"wrote {baseline_path}")
    else:
        baseline = json.loads(baseline_path.read_text())
        for name, values in figures.items():
            problems += compare_to_baseline(name, values, baseline)
    lines = [f"{'program':<12}{'figure':<17}{'baseline':>16}{'now':>16}{'change':>9}"]
    for name, values in figures.items():
        for figure in GATE_FIGURES:
            old = baseline["figures"].get(name, {}).get(figure)
            new = values[figure]
            change = "-" if old is None else f"{(new - old) / max(abs(old), 1.0):+.1%}"
            old_text = "-" if old is None else f"{old:,.0f}"
            lines.append(f"{name:<12}{figure:<17}{old_text:>16}{new:>16,.0f}{change:>9}")
    for name, c in checks.items():
        lines.append(f"compiles {name}: first call {c['first_call_compiles']}, second call "
                     f"{c['second_call_compiles']}")
    print("\n".join(lines))
    for p in problems:
        print(f"FAIL {p}")
    if problems and not args.update_baseline:
        print(REFRESH_ADVICE)
    _write_json(args.json, {"benchmark": "gates", "figures": figures,
                            "compile_checks": checks, "problems": problems,
                            "machine": _machine()})
    return 1 if problems else 0


# --- env / train / reference / all subcommands ----------------------------------------

# Full sizes (make bench) and --quick sizes (tests, CI smoke). None = not applicable.
SIZES = {
    "full": {"envs": "1,64,1024,4096", "steps": 100, "osqp_envs": "1,64", "osqp_steps": 10,
             "policy_envs": None, "reference_steps": 20, "train_envs": "64,256",
             "repeats": 3, "batches": ",".join(map(str, QP_BATCHES)),
             "osqp_batches": ",".join(map(str, OSQP_BATCHES))},
    "quick": {"envs": "1,4", "steps": 5, "osqp_envs": "1", "osqp_steps": 2,
              "policy_envs": None, "reference_steps": 3, "train_envs": "4",
              "repeats": 1, "batches": "1,64", "osqp_batches": "1"},
}
QUICK_PPO = PPOConfig(num_envs=4, num_steps=8, epochs=1, minibatches=2)


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", default=None, metavar="PATH", help="write results here")
    parser.add_argument("--quick", action="store_true",
                        help="tiny sizes everywhere (tests, CI smoke); explicit flags win")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed repeats per measurement, best kept (default: 3; quick 1)")
    parser.add_argument("--seed", type=int, default=0, help="episode/instance seed (default 0)")
    parser.add_argument("--scenario", default="poc",
                        help="named scenario (default: poc, 4 agents and 4 obstacles)")
    parser.add_argument("--reference-steps", type=int, default=None,
                        help="steps of the NumPy + cvxpy/Clarabel reference episode (default: 20; "
                             "quick 3)")


def _add_env(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--envs", default=None,
                        help="environment counts E, exact solver (default: 1,64,1024,4096)")
    parser.add_argument("--steps", type=int, default=None,
                        help="steps per rollout, exact and policy (default: 100)")
    parser.add_argument("--osqp-envs", default=None,
                        help="the E (among --envs) at which osqp runs too, or 'none'; it is "
                             "~1000x slower (default: 1,64)")
    parser.add_argument("--osqp-steps", type=int, default=None,
                        help="steps per osqp rollout (default: 10)")
    parser.add_argument("--policy-envs", default=None,
                        help="E for the policy-driven rollouts (default: --envs)")


def _add_train(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--train-envs", default=None,
                        help="num_envs of the timed PPO updates; the first is profiled and "
                             "its memory reported (default: 64,256, i.e. the default "
                             "PPOConfig and one larger E; quick: 4 with a tiny config)")
    parser.add_argument("--no-profile", action="store_true",
                        help="skip the QP/GNN/env/PPO profile of the update")


def _add_qp_sizes(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--batches", default=None,
                        help="qp bench batch sizes (default: 1,1024,4096,65536)")
    parser.add_argument("--osqp-batches", default=None,
                        help="qp bench batches where osqp runs too (default: 1,1024,4096)")
    parser.add_argument("--osqp-tol", type=float, default=SolverConfig.tol,
                        help="osqp tolerance in the qp bench (default: %(default)s)")
    parser.add_argument("--osqp-maxiter", type=int, default=SolverConfig.maxiter,
                        help="osqp iteration cap in the qp bench (default: %(default)s)")


def add_env_arguments(parser):
    _add_common(parser)
    _add_env(parser)


def add_train_arguments(parser):
    _add_common(parser)
    _add_train(parser)


def add_reference_arguments(parser):
    _add_common(parser)


def add_all_arguments(parser):
    _add_common(parser)
    _add_env(parser)
    _add_train(parser)
    _add_qp_sizes(parser)


def _resolve(args: argparse.Namespace) -> argparse.Namespace:
    """Fill the flags left at None from the full or quick sizes, and validate them."""
    sizes = SIZES["quick" if args.quick else "full"]
    for name, value in sizes.items():
        if hasattr(args, name) and getattr(args, name) is None:
            setattr(args, name, value)
    _check_json(args)
    if args.repeats < 1:
        raise InputError(f"--repeats must be >= 1, got {args.repeats}")
    if args.reference_steps < 1:
        raise InputError(f"--reference-steps must be >= 1, got {args.reference_steps}")
    try:
        args.scenario_obj = scenarios.get_scenario(args.scenario)
    except scenarios.ScenarioError as err:
        raise InputError(f"--scenario: {err}") from None
    if hasattr(args, "envs"):
        args.envs = _batch_list(args.envs, "--envs")
        args.osqp_envs = () if args.osqp_envs.strip().lower() == "none" else tuple(
            e for e in _batch_list(args.osqp_envs, "--osqp-envs") if e in args.envs)
        args.policy_envs = (args.envs if args.policy_envs is None
                            else _batch_list(args.policy_envs, "--policy-envs"))
        for flag in ("steps", "osqp_steps"):
            if getattr(args, flag) < 1:
                raise InputError(f"--{flag.replace('_', '-')} must be >= 1")
    if hasattr(args, "train_envs"):
        envs = _batch_list(args.train_envs, "--train-envs")
        base = QUICK_PPO if args.quick else PPOConfig()
        try:
            args.ppo_configs = [dataclasses.replace(base, num_envs=e) for e in envs]
        except ValueError as err:
            raise InputError(f"--train-envs: {err}") from None
    args.policy_config = GATE_POLICY if args.quick else PolicyConfig()
    return args


def _run_reference(args):
    _progress(f"reference: NumPy loop with {', '.join(REFERENCE_BACKENDS)}, "
              f"{args.reference_steps} steps x 1 env ...")
    return bench_reference(args.scenario_obj, args.reference_steps, args.repeats, args.seed)


def _run_env(args):
    return bench_env(args.scenario_obj, args.envs, args.steps, args.osqp_envs,
                     args.osqp_steps, args.policy_envs, args.policy_config, args.repeats,
                     args.seed)


def _run_train(args):
    return bench_train(args.scenario_obj, args.ppo_configs, args.policy_config, args.repeats,
                       profile=not args.no_profile, seed=args.seed)


def _report(name: str, args, **parts) -> dict[str, Any]:
    report = {"benchmark": name, "quick": bool(args.quick), "scenario": args.scenario}
    report.update({k: v for k, v in parts.items() if v is not None})
    report["ratios"] = _ratios(parts.get("reference"), parts.get("env"), parts.get("train"),
                               parts.get("qp"))
    report["targets"] = {"rollout_vs_reference": ROLLOUT_TARGET,
                         "train_vs_reference": TRAIN_TARGET}
    return report


def _finish(report: dict[str, Any], args, machine: dict[str, Any]) -> int:
    report["machine"] = machine
    print(bench_table(report))
    _write_json(args.json, report)
    return 0


def run_reference(args):
    args = _resolve(args)
    machine = _machine()
    return _finish(_report("reference", args, reference=_run_reference(args)), args, machine)


def run_env(args):
    args = _resolve(args)
    machine = _machine()
    ref = _run_reference(args)
    return _finish(_report("env", args, reference=ref, env=_run_env(args)), args, machine)


def run_train(args):
    args = _resolve(args)
    machine = _machine()
    ref = _run_reference(args)
    return _finish(_report("train", args, reference=ref, train=_run_train(args)), args,
                   machine)


def run_all(args):
    args = _resolve(args)
    args.batches, args.osqp_batches = _check_qp_args(args)
    machine = _machine()
    start = time.perf_counter()
    ref = _run_reference(args)
    # Train first, so that the peak RSS it reports is not the env bench's at E = 4096.
    train_report = _run_train(args)
    env_report = _run_env(args)
    qp_report = bench_qp(args.batches, args.osqp_batches, args.osqp_tol, args.osqp_maxiter,
                         args.repeats, args.seed)
    report = _report("all", args, reference=ref, env=env_report, train=train_report,
                     qp=qp_report)
    report["wall_s"] = time.perf_counter() - start
    return _finish(report, args, machine)


# --- the readable table ------------------------------------------------------------------

def _si(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{unit}"
    return f"{x:.3g}"


def _times(ratio: float) -> str:
    return f"{ratio:,.0f}x" if ratio >= 10 else f"{ratio:.2g}x"


def bench_table(report: dict[str, Any]) -> str:
    lines: list[str] = []
    ref = report.get("reference")
    if ref is not None:
        lines.append("== reference: NumPy/Python loop, one QP per agent per step ==")
        for backend, row in ref.get("backends", {REFERENCE_BACKENDS[0]: ref}).items():
            lines.append(
                f"{backend:<9} {ref['envs']} env x {ref['steps']} steps x {ref['agents']} "
                f"agents: {_si(row['agent_steps_per_s'])} agent-steps/s; max |u - "
                f"u_env.step| = {row['max_abs_du_vs_env_step']:.1e} m/s (at env.step's "
                f"states {row['max_abs_du_vs_env_step_open_loop']:.1e}), statuses agree: "
                f"{row['solved_status_agrees']}; jcbf on the same episode (E = 1): "
                f"{_times(row['jax_same_episode_vs_reference'])}")
        lines += [f"jcbf on the same episode (E = 1, jitted): "
                  f"{_si(ref['jax_same_episode']['agent_steps_per_s'])} agent-steps/s; "
                  f"'vs ref' below is against {REFERENCE_BACKENDS[0]}", ""]
    env_report = report.get("env")
    if env_report is not None:
        lines.append("== env: rollouts on " + env_report["scenario"]
                     + " (agent-steps/s after warm-up; compile apart) ==")
        lines.append(f"{'kind':<11}{'solver':<7}{'E':>6}{'steps':>6}{'agent-steps/s':>15}"
                     f"{'s/call':>10}{'cpu/wall':>9}{'compile s':>10}{'vs ref':>10}"
                     f"{'infeasible':>11}")
        for r in env_report["rows"]:
            vs = _times(r['agent_steps_per_s'] / ref['agent_steps_per_s']) if ref else "-"
            lines.append(f"{r['kind']:<11}{r['solver']:<7}{r['envs']:>6}{r['steps']:>6}"
                         f"{_si(r['agent_steps_per_s']):>15}{r['seconds_per_call']:>10.3g}"
                         f"{r['cpu_seconds_per_call'] / r['seconds_per_call']:>9.2f}"
                         f"{r['compile_s']:>10.2f}{vs:>10}"
                         f"{r['status_shares']['infeasible']:>11.3f}")
        for s in env_report["skipped"]:
            lines.append(f"skipped: {s['kind']} {s['solver']} at E = {s['envs']} "
                         f"({s['reason']})")
        lines.append("")
    train_report = report.get("train")
    if train_report is not None:
        lines.append("== train: full PPO updates (rollout + GAE + epochs x minibatches) ==")
        lines.append(f"{'E':>6}{'T':>5}{'epochs':>7}{'mb':>4}{'agent-steps/upd':>16}"
                     f"{'s/update':>10}{'agent-steps/s':>15}{'compile s':>10}{'vs ref':>10}")
        for r in train_report["rows"]:
            vs = _times(r['agent_steps_per_s'] / ref['agent_steps_per_s']) if ref else "-"
            lines.append(f"{r['num_envs']:>6}{r['num_steps']:>5}{r['epochs']:>7}"
                         f"{r['minibatches']:>4}{r['agent_steps_per_update']:>16,}"
                         f"{r['seconds_per_call']:>10.3g}{_si(r['agent_steps_per_s']):>15}"
                         f"{r['compile_s']:>10.2f}{vs:>10}")
        prof = train_report.get("profile")
        if prof is not None:
            lines.append(f"profile of one update at E = {prof['num_envs']} "
                         f"({prof['update_s']:.3g} s; estimate by subtraction, see JSON "
                         "'method'):")
            for k, v in prof["seconds_per_update"].items():
                lines.append(f"  {k:<14}{v:>9.3f} s {prof['percent_of_update'][k]:>6.1f} %")
        mem = train_report.get("memory")
        if mem is not None and "xla_total_bytes" in mem:
            lines.append(f"memory of the update at E = {mem['num_envs']}: XLA temp "
                         f"{mem['temp_bytes'] / 2**20:.1f} MiB + arguments "
                         f"{mem['argument_bytes'] / 2**20:.1f} MiB + outputs "
                         f"{mem['output_bytes'] / 2**20:.1f} MiB = "
                         f"{mem['xla_total_bytes'] / 2**20:.1f} MiB; process peak RSS "
                         f"{(mem['process_peak_rss_bytes'] or 0) / 2**20:.0f} MiB")
        lines.append("")
    if report.get("qp") is not None:
        lines += ["== qp: batched QP solvers ==", _qp_table(report["qp"]), ""]
    ratios = report.get("ratios", {})
    if ratios:
        lines.append("== ratios ==")
        r = ratios.get("rollout_vs_reference")
        if r:
            lines.append(f"policy rollouts vs reference: {_times(r['value'])} at E = "
                         f"{r['envs']} (target >= {r['target']:,}x)")
        r = ratios.get("train_vs_reference")
        if r:
            lines.append(f"PPO training vs reference: {_times(r['value'])} at num_envs = "
                         f"{r['num_envs']} (default config "
                         f"{_times(r['default_config_value'])}; target >= {r['target']:,}x)")
        for backend in REFERENCE_BACKENDS[1:]:
            for name, label in (("rollout_vs_reference", "policy rollouts"),
                                ("train_vs_reference", "PPO training")):
                value = ratios.get(f"{name}_{backend}")
                if value is not None:
                    lines.append(f"{label} vs the {backend} reference: {_times(value)}")
        r = ratios.get("exact_vs_osqp")
        if r:
            lines.append(f"exact vs osqp: {_times(r['value'])} at batch {r['batch']} "
                         f"({r['source']})")
    if "machine" in report:
        lines.append(_machine_line(report["machine"]))
    return "\n".join(lines)


# --- entry point ---------------------------------------------------------------------

# name -> (help, add its arguments, run it)
SUBCOMMANDS: dict[str, tuple[str, Callable, Callable]] = {
    "qp": ("QP solvers side by side: QPs/s, compile time, flops per QP",
           add_qp_arguments, run_qp),
    "env": ("fixed-CBF (exact, osqp) and policy-driven rollouts: agent-steps/s vs E, and "
            "the ratio to the NumPy + cvxpy/Clarabel reference", add_env_arguments, run_env),
    "train": ("full PPO updates: agent-steps/s, compile time, profile (QP/GNN/env/PPO), "
              "memory, ratio to the reference", add_train_arguments, run_train),
    "reference": ("the NumPy + cvxpy/Clarabel reference loop alone, checked against env.step",
                  add_reference_arguments, run_reference),
    "all": ("reference, train, env and qp in one process, with the ratios (make bench)",
            add_all_arguments, run_all),
    "gates": ("the CI speed gates: cost-analysis figures vs tests/data/perf_baseline.json, "
              "compile counts; --update-baseline rewrites the baseline",
              add_gates_arguments, run_gates),
}


class _Parser(argparse.ArgumentParser):
    """Usage errors become InputError, hence one line on stderr and exit 2 via cli_main."""

    def error(self, message):
        raise InputError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m jcbf.bench", description="jcbf benchmarks.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=_Parser)
    for name, (help_text, add_arguments, run) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        add_arguments(p)
        p.set_defaults(run=run)
    return parser


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
