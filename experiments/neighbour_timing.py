"""Times the two neighbour-table backends (jcbf.model.neighbours) on large random layouts.

``python experiments/neighbour_timing.py [--agents 1024 4096] [--k 16] [--reps 5]``: for
each team size, the random layout (``random_scenario(N, N // 16, seed 0)``), then the
jitted agent and obstacle tables of both backends, timed after compilation (median of
--reps calls). One line of JSON per (N, table, backend). Not a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import jax.numpy as jnp

from jcbf.model import neighbours as nb
from jcbf.scenarios import arena_side, random_scenario

SIGMA = 2.0
STATIC = ("k", "backend", "cell_capacity", "arena", "cell_size")


def timed(fn, *args, reps: int):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return out, compile_s, statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[1024, 4096])
    parser.add_argument("--k", type=int, default=16)
    parser.add_argument("--capacity", type=int, nargs="+", default=[16, 32])
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    for n in args.agents:
        s = random_scenario(n, n // 16, 0)
        half = arena_side(n) / 2
        arena = (-half, -half, half, half)
        f32 = lambda x: jnp.asarray(x, jnp.float32)
        pos, radii, mask = f32(s.starts), f32(s.agent_radii), jnp.ones(n, bool)
        obs, obs_r = f32(s.obstacles), f32(s.obstacle_radii)
        obs_mask = jnp.ones(s.num_obstacles, bool)
        runs = [("dense", {})] + [("cells", dict(cell_capacity=c, arena=arena))
                                  for c in args.capacity]
        for table in ("agents", "obstacles"):
            fn = jax.jit(nb.agent_table if table == "agents" else nb.obstacle_table,
                         static_argnames=STATIC)
            for backend, opts in runs:
                if backend == "cells":
                    opts = dict(opts, cell_size=SIGMA if table == "agents" else SIGMA + 0.5)
                inputs = ((pos, radii, mask, SIGMA) if table == "agents" else
                          (pos, radii, mask, obs, obs_r, obs_mask, SIGMA))
                out, compile_s, run_s = timed(
                    lambda *a, fn=fn, backend=backend, opts=opts: fn(
                        *a, k=args.k, backend=backend, **opts), *inputs, reps=args.reps)
                print(json.dumps(dict(
                    agents=n, obstacles=s.num_obstacles, table=table, backend=backend,
                    k=args.k, cell_capacity=opts.get("cell_capacity"),
                    compile_s=round(compile_s, 3), run_ms=round(run_s * 1e3, 2),
                    cell_overflow=int(out.cell_overflow),
                    truncated=int(out.truncated.sum()), max_count=int(out.count.max()))),
                    flush=True)


if __name__ == "__main__":
    main()
