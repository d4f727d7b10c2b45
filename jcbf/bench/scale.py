"""The ``scale`` bench: environment steps of large teams, capped QPs, O(N K) or not.

Every layout is :func:`jcbf.scenarios.random_scenario` at its default density (0.5
agents/m^2), N / 8 obstacles, goals within GOAL_DISTANCE of their starts; every QP keeps
the K_a = 8 agent and K_o = 4 obstacle neighbours of smallest clearance from one cell-list
table per step (:mod:`jcbf.model.tables`). Rows:

* ``step``: one environment (E = 1) of N agents, N = 16 ... 4,096, for a fixed CBF
  ((zeta, eta) = (1, 1.5)) and for the GNN policy (an untrained
  :class:`jcbf.policies.OnlineCBF` with mean aggregation: the cost of a trained one):
  STEPS steps in one ``lax.scan``, best of `repeats`; agent-steps/s, XLA's flops and
  temporary bytes of one step (cost and memory analysis of a one-step program) and the
  scan's compile time;
* ``batch``: E x N at a constant N E (fixed CBF), the same scan vmapped over E;
* ``episode``: one 1,024-agent fixed-CBF episode of up to 500 steps
  (:func:`jcbf.rollout.team.team_rollout`), wall time, compile time and its reach and
  safety rates.

The goals of issue 14 are checked in the report: policy-step time from N = 1,024 to 4,096
grows by at most 5x, the episode takes under 60 s, and compiling at N = 1,024 under 30 s.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp

from jcbf.bench.costs import cost_figures
from jcbf.bench.timing import aot, check_sizes, progress, time_compiled
from jcbf.config import ControllerConfig, PolicyConfig
from jcbf.model import env
from jcbf.policies import FixedCBF, OnlineCBF, init
from jcbf.rollout.step import policy_step
from jcbf.rollout.team import team_metrics, team_rollout
from jcbf.scenarios import random_scenario

SIZES = (16, 64, 256, 1024, 4096)
BATCHES = ((256, 16), (64, 64), (16, 256), (4, 1024), (1, 4096))  # (E, N), N E = 4,096
STEPS = 50
EPISODE_AGENTS = 1024
EPISODE_STEPS = 500
GOAL_DISTANCE = 4.0  # m
ROWS = (8, 4)  # (K_a, K_o)
THETA = (1.0, 1.0, 1.5, 1.5)
GOALS = {"policy_growth_1024_to_4096": 5.0, "episode_s": 60.0, "compile_s_at_1024": 30.0}


def scale_params(num_agents: int, seed: int = 0, backend: str = "cells") -> env.EnvParams:
    """Capped EnvParams of the bench's random layout of `num_agents` agents."""
    scenario = random_scenario(num_agents, num_agents // 8, seed, goal_distance=GOAL_DISTANCE)
    config = ControllerConfig(qp_agent_rows=ROWS[0], qp_obstacle_rows=ROWS[1],
                              neighbour_backend=backend)
    # (At N <= K_a + 1 with few obstacles the cap covers everyone and is no cap.)
    return env.make_env_params(scenario, config)


def _one_step(params, policy):
    """state, key -> next state: one step with its tables (what each scan step runs)."""

    def step(state, step_key):
        return policy_step(step_key, state, params, policy).state

    return step


def _steps(params, policy, steps: int):
    """A function (state, key) -> final positions [N, 2] of `steps` steps from `state`
    (no auto-reset: a done episode keeps stepping, which costs the same)."""
    step = _one_step(params, policy)

    def run(state, key):
        state, _ = jax.lax.scan(lambda s, k: (step(s, k), None), state,
                                jax.random.split(key, steps))
        return state.positions

    return run


def _initial_states(params, envs: int):
    """E initial states: the layout translated by a different random offset (up to 1 m,
    inside the cell grid's margin) per environment. The layouts are unperturbed, so
    without the offsets every environment would start from the same state and, the
    fixed CBF ignoring its keys, ``vmap`` would compute one environment and broadcast
    it; a translation leaves the work unchanged."""
    state = env.reset(jax.random.PRNGKey(0), params)
    offsets = jax.random.uniform(jax.random.PRNGKey(1), (envs, 1, 2), minval=-1.0,
                                 maxval=1.0)
    move = lambda x: x[None] + offsets
    return state.replace(
        positions=move(state.positions), goals=move(state.goals),
        starts=move(state.starts), obstacles=move(state.obstacles),
        velocities=jnp.broadcast_to(state.velocities, (envs, *state.velocities.shape)),
        reached=jnp.broadcast_to(state.reached, (envs, *state.reached.shape)),
        t=jnp.broadcast_to(state.t, (envs,)), done=jnp.broadcast_to(state.done, (envs,)))


def _measure(params, policy, envs: int, steps: int, repeats: int) -> dict:
    """Time `steps` steps of `envs` environments in one scan (vmapped when envs > 1); the
    flops and temporaries of ONE step come from a program of one step (XLA's cost
    analysis counts a loop body once, whatever its trip count). steps = 1 times that
    one-step program itself (one compile instead of two: the --quick smoke test)."""
    run, step = _steps(params, policy, steps), _one_step(params, policy)
    keys = jax.random.split(jax.random.PRNGKey(0), envs)
    states = _initial_states(params, envs)
    if envs == 1:
        args = (jax.tree.map(lambda x: x[0], states), keys[0])
    else:
        run, step = jax.vmap(run), jax.vmap(step)
        args = (states, keys)
    one, one_compile_s = aot(step, args)
    if steps == 1:
        compiled, compile_s = one, one_compile_s
    else:
        compiled, compile_s = aot(run, args)
    figures = cost_figures(one)
    memory = one.memory_analysis()
    timing, _ = time_compiled(compiled, args, repeats)
    per_step = timing["seconds_per_call"] / steps
    return {"seconds_per_step": per_step,
            "agent_steps_per_s": params.num_agents * envs / per_step,
            "flops_per_step": figures["flops"],
            "temp_bytes": None if memory is None else int(memory.temp_size_in_bytes),
            "compile_s": compile_s}


def bench_scale(sizes: Sequence[int] = SIZES, batches: Sequence[tuple[int, int]] = BATCHES,
                steps: int = STEPS, episode_agents: int | None = EPISODE_AGENTS,
                episode_steps: int = EPISODE_STEPS, repeats: int = 2,
                policy_config: PolicyConfig = PolicyConfig(aggregation="mean")) -> dict:
    """The scale report (see the module docstring)."""
    sizes = check_sizes("sizes", sizes)
    steps = check_sizes("steps", [steps])[0]
    fixed = FixedCBF(jnp.asarray(THETA))
    key = jax.random.PRNGKey(0)
    rows = []
    for n in sizes:
        params = scale_params(n)
        net = init(jax.random.PRNGKey(0), params, policy_config)
        online = OnlineCBF(net, params, policy_config)
        for name, policy in (("fixed", fixed), ("policy", online)):
            progress(f"scale: N = {n}, {name}, {steps} steps ...")
            rows.append({"kind": "step", "policy": name, "agents": n, "envs": 1,
                         **_measure(params, policy, 1, steps, repeats)})
    for e, n in batches:
        params = scale_params(n)
        progress(f"scale: E = {e} x N = {n}, fixed, {steps} steps ...")
        rows.append({"kind": "batch", "policy": "fixed", "agents": n, "envs": e,
                     **_measure(params, fixed, e, steps, repeats)})
    report = {"benchmark": "scale", "rows": rows, "steps": steps,
              "rows_per_qp": 1 + ROWS[0] + ROWS[1] + 4,
              "layout": {"density": 0.5, "obstacles_per_agent": 1 / 8,
                         "goal_distance_m": GOAL_DISTANCE, "backend": "cells"}}
    if episode_agents:
        params = scale_params(episode_agents)
        progress(f"scale: one {episode_agents}-agent episode of up to {episode_steps} "
                 "steps ...")
        episode = lambda k: team_metrics(team_rollout(k, params, fixed, episode_steps))
        compiled, compile_s = aot(episode, (key,))
        start = time.perf_counter()
        metrics = jax.device_get(compiled(key))
        report["episode"] = {"agents": episode_agents, "compile_s": compile_s,
                             "seconds": time.perf_counter() - start,
                             **{k: float(v) for k, v in metrics.items()}}
    report["goals"] = _goals(report)
    return report


def _goals(report: dict) -> dict:
    def step_row(policy, n):
        return next((r for r in report["rows"] if r["kind"] == "step"
                     and r["policy"] == policy and r["agents"] == n), None)

    out = {}
    small, large = step_row("policy", 1024), step_row("policy", 4096)
    if small and large:
        growth = large["seconds_per_step"] / small["seconds_per_step"]
        out["policy_growth_1024_to_4096"] = {
            "value": growth, "goal": GOALS["policy_growth_1024_to_4096"],
            "met": growth <= GOALS["policy_growth_1024_to_4096"]}
    if "episode" in report:
        seconds = report["episode"]["seconds"]
        out["episode_s"] = {"value": seconds, "goal": GOALS["episode_s"],
                            "met": seconds < GOALS["episode_s"]}
    compiles = [r["compile_s"] for r in report["rows"] if r["kind"] == "step"
                and r["agents"] == 1024]
    if compiles:
        worst = max(compiles)
        out["compile_s_at_1024"] = {"value": worst, "goal": GOALS["compile_s_at_1024"],
                                    "met": worst < GOALS["compile_s_at_1024"]}
    return out


def scale_table(report: dict) -> str:
    """Markdown: the step and batch rows, then the episode and the goals."""
    lines = ["| kind | policy | E | N | agent-steps/s | ms / step | MFLOP / step | "
             "temp MiB | compile (s) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in report["rows"]:
        temp = "-" if r["temp_bytes"] is None else f"{r['temp_bytes'] / 2**20:.1f}"
        lines.append(f"| {r['kind']} | {r['policy']} | {r['envs']} | {r['agents']} | "
                     f"{r['agent_steps_per_s']:.3g} | {r['seconds_per_step'] * 1e3:.2f} | "
                     f"{r['flops_per_step'] / 1e6:.2f} | {temp} | {r['compile_s']:.1f} |")
    if "episode" in report:
        e = report["episode"]
        lines.append(f"\nepisode: {e['agents']} agents, {e['length']:.0f} steps in "
                     f"{e['seconds']:.1f} s (compile {e['compile_s']:.1f} s): reach rate "
                     f"{e['reach_rate']:.3f}, safety rate {e['safety_rate']:.3f}, "
                     f"truncated {e['truncated_rate']:.3f}, uncertified "
                     f"{e['uncertified_rate']:.2e} of agent-steps")
    for name, goal in report["goals"].items():
        lines.append(f"goal {name}: {goal['value']:.2f} vs {goal['goal']:g}: "
                     f"{'met' if goal['met'] else 'not met'}")
    return "\n".join(lines)
