"""The ``reference`` bench: the research-code loop (:mod:`jcbf.bench.reference`) timed on
one episode, and checked to compute the JAX environment's controls.

The loop (NumPy + one QP solve per agent per step) plays environment 0 of the env bench's
episodes with the fixed CBF parameters, once per backend of :data:`REFERENCE_BACKENDS`,
best of `repeats` wall-clock runs after a one-step warm-up. Its controls are compared with
``env.step``'s (exact solver) closed loop and open loop (the same QPs at env.step's own
states), and the jitted JAX rollout of the same single episode (E = 1) is timed too, so
that the ratio at equal work sits next to the ratios at the best batch
(:mod:`jcbf.bench.ratios`).
"""

from __future__ import annotations

import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import policies, rollout
from jcbf.bench import reference
from jcbf.bench.instances import FIXED_THETA, env_params, episode_keys, real_agents
from jcbf.bench.timing import aot, check_repeats_and_seed, time_compiled
from jcbf.common.validate import check_int
from jcbf.config import ControllerConfig, SolverConfig
from jcbf.model import qp
from jcbf.scenarios import Scenario

# The reference loop's QP packages; the first is the reference of the ratios (the way
# research code usually solves them: a cvxpy problem per agent per step), the others are
# reported beside it (Clarabel called directly, without a modelling layer, is ~25x faster).
REFERENCE_BACKENDS = ("cvxpy", "clarabel")


def check_reference_inputs(num_steps: int, repeats: int, seed: int) -> None:
    """Validate :func:`bench_reference`'s arguments (InputError naming the field)."""
    check_repeats_and_seed(repeats, seed)
    check_int("num_steps", num_steps, 1)


def bench_reference(scenario: Scenario, num_steps: int, repeats: int, seed: int = 0
                    ) -> dict[str, Any]:
    """The research-code loop (:mod:`jcbf.bench.reference`: NumPy + one QP solve per agent per
    step, with each of REFERENCE_BACKENDS) on environment 0 of the env bench's episodes,
    timed in this process, and its controls checked against the JAX environment's (exact
    solver) on the same steps.

    Also times the jitted JAX rollout of the same single episode (E = 1), so the ratio at
    equal work is in the report next to the ratios at the best batch.
    """
    check_reference_inputs(num_steps, repeats, seed)
    params = env_params(scenario, SolverConfig(name="exact"))
    n = real_agents(params)
    key = episode_keys(seed, 1)[0]
    theta = jnp.asarray(FIXED_THETA, jnp.float32)
    policy_fn = policies.FixedCBF(theta)
    compiled, compile_s = aot(rollout.rollout, (key, params, policy_fn), num_steps=num_steps)
    jax_timing, traj = time_compiled(compiled, (key, params, policy_fn), repeats)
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
