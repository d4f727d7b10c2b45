"""Latency of one robot's command: p50 and p99 of single calls, as a robot makes them.

For each number of sensed neighbours K (slots sized to K, 4 obstacles) it times, one
call at a time (a robot's control loop: no batching, every call waits for its result):

* ``act``: :meth:`jcbf.robot.RobotController.act` on a plain dict observation, the whole
  host path (checks, padding into the reusable buffer, the one compiled call, the
  command back as numpy);
* ``core``: that compiled call alone (:meth:`~jcbf.robot.RobotController.packed_call`)
  on an already packed observation: the GNN + QP, one transfer in and one out;
* ``act_padded``: the jitted core on a padded observation struct (11 arrays in, 5 out);
* ``exported``: the ``jax.export`` artifact (:mod:`jcbf.export`) through its jax-only
  loader, ``ExportedController.act`` on the same dict;
* ``serve``: the JSON-lines server loop (:func:`jcbf.export.loader.serve`, what
  ``python -m jcbf.robot serve`` runs) over the artifact, in-process: its sustained rate
  in observations per second, JSON parsing and writing included (``serve_per_second``).

Observations are random but valid: neighbours within sigma of the robot, at least a
diameter apart, moving at up to u_max; the GNN is an initialised network of the default
architecture (the cost of a call does not depend on the weights' values). The first
calls (compilation) are excluded and reported apart.
"""

from __future__ import annotations

import io
import json
import tempfile
import time
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from jcbf.bench.timing import check_sizes, progress
from jcbf.config import ControllerConfig, PolicyConfig
from jcbf.export import export_controller
from jcbf.export.loader import load as load_exported
from jcbf.export.loader import serve
from jcbf.model import env
from jcbf.policies import gnn
from jcbf.robot import RobotController
from jcbf.scenarios import get_scenario

NEIGHBOURS = (4, 16, 64)
OBSTACLES = 4
CALLS = 2000
WARMUP_CALLS = 20
GOAL_P99_MS = 1.0  # issue 15: p99 under 1 ms at 16 neighbours


def random_observation(rng: np.random.Generator, num_neighbours: int, num_obstacles: int,
                       config: ControllerConfig) -> dict[str, Any]:
    """A valid observation dict: neighbours and obstacles within sigma, none overlapping
    the robot (at the origin, heading for a goal 3 m away)."""
    def ring(count, low, high):
        radius = rng.uniform(low, high, count)
        angle = rng.uniform(0, 2 * np.pi, count)
        return np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)

    neighbours = [{"position": p.tolist(), "radius": 0.15,
                   "velocity": rng.uniform(-config.u_max, config.u_max, 2).tolist()}
                  for p in ring(num_neighbours, 0.4, config.sigma * 0.95)]
    obstacles = [{"centre": c.tolist(), "radius": 0.5}
                 for c in ring(num_obstacles, 0.8, config.sigma)]
    return {"position": [0.0, 0.0], "velocity": [0.1, 0.0], "goal": [3.0, 0.5],
            "radius": 0.15, "neighbours": neighbours, "obstacles": obstacles}


def percentiles(seconds: Sequence[float]) -> dict[str, float]:
    """p50, p99, mean and max of call times, in milliseconds."""
    ms = np.asarray(seconds, np.float64) * 1e3
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "max_ms": float(ms.max()), "calls": int(ms.size)}


def time_calls(fn, inputs: Sequence[Any], warmup: int = WARMUP_CALLS) -> dict[str, float]:
    """Each call of fn(x) for x in inputs (cycled), timed alone after `warmup` calls;
    the first call's time (compilation) is reported as first_call_ms."""
    start = time.perf_counter()
    jax.block_until_ready(fn(inputs[0]))
    first = time.perf_counter() - start
    for k in range(warmup):
        jax.block_until_ready(fn(inputs[k % len(inputs)]))
    times = []
    for x in inputs:
        start = time.perf_counter()
        jax.block_until_ready(fn(x))
        times.append(time.perf_counter() - start)
    return {**percentiles(times), "first_call_ms": first * 1e3}


def bench_robot(neighbours: Sequence[int] = NEIGHBOURS, calls: int = CALLS,
                seed: int = 0, policy_config: PolicyConfig = PolicyConfig()) -> dict:
    """The latency table: one row per (K, path); see the module docstring."""
    neighbours = check_sizes("neighbours", neighbours)
    calls = check_sizes("calls", [calls])[0]
    config = ControllerConfig()
    rng = np.random.default_rng(seed)
    shapes = env.make_env_params(get_scenario("poc"), config)
    net_params = gnn.init(jax.random.PRNGKey(seed), shapes, policy_config)
    rows = []
    for k in neighbours:
        controller = RobotController(net_params, policy_config, config, max_neighbours=k,
                                     max_obstacles=OBSTACLES)
        observations = [random_observation(rng, k, OBSTACLES, config) for _ in range(calls)]
        padded = [controller.pad(obs).view for obs in observations[:calls]]
        progress(f"robot: {k} neighbours, {calls} single calls per path ...")
        rows.append({"neighbours": k, "path": "act",
                     **time_calls(controller.act, observations)})
        packed = [controller.pad(obs).flat for obs in observations]
        rows.append({"neighbours": k, "path": "core",
                     **time_calls(controller.packed_call(), packed)})
        rows.append({"neighbours": k, "path": "act_padded",
                     **time_calls(controller.act_padded, padded)})
        with tempfile.TemporaryDirectory() as folder:
            export_controller(controller, folder, platforms=("cpu",))
            exported = load_exported(folder)
            rows.append({"neighbours": k, "path": "exported",
                         **time_calls(exported.act, observations)})
            lines = [json.dumps(obs).encode() + b"\n" for obs in observations]
            stats = serve(exported.act, lines, io.StringIO())
            rows.append({"neighbours": k, "path": "serve", "calls": stats["lines"],
                         "mean_ms": 1e3 * stats["seconds"] / stats["lines"],
                         "serve_per_second": stats["lines_per_second"]})
    at_goal = {r["path"]: r for r in rows if r["neighbours"] == 16}
    met = lambda path: None if path not in at_goal else at_goal[path]["p99_ms"] < GOAL_P99_MS
    return {"benchmark": "robot", "obstacles": OBSTACLES, "calls": calls,
            "policy_config": {"hidden": policy_config.hidden}, "rows": rows,
            "goal": {"p99_ms_below": GOAL_P99_MS, "at_neighbours": 16,
                     "met": met("act"), "exported_met": met("exported")}}


def robot_table(report: dict) -> str:
    """Markdown: K, path, p50, p99, mean, max (ms), first call (ms)."""
    lines = ["| sensed neighbours | path | p50 (ms) | p99 (ms) | mean (ms) | max (ms) | "
             "first call (ms) |", "|---|---|---|---|---|---|---|"]
    for r in report["rows"]:
        if r["path"] == "serve":
            lines.append(f"| {r['neighbours']} | serve | {r['serve_per_second']:.0f} "
                         f"observations/s sustained (mean {r['mean_ms']:.3f} ms each) "
                         f"| | | | |")
            continue
        lines.append(f"| {r['neighbours']} | {r['path']} | {r['p50_ms']:.3f} | "
                     f"{r['p99_ms']:.3f} | {r['mean_ms']:.3f} | {r['max_ms']:.2f} | "
                     f"{r['first_call_ms']:.0f} |")
    goal = report["goal"]
    for key, path in (("met", "act"), ("exported_met", "exported")):
        if goal.get(key) is not None:
            lines.append(f"\ngoal: {path} p99 < {goal['p99_ms_below']:g} ms at "
                         f"{goal['at_neighbours']} neighbours: "
                         f"{'met' if goal[key] else 'not met'}")
    return "\n".join(lines)
