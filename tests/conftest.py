"""Shared fixtures: small hand-made scenarios and jitted functions compiled once per session.

Compilation is the main cost of these tests (jaxopt BoxOSQP takes seconds to compile), so
every test that steps the environment or solves the agents' QPs goes through the session
fixtures below, and the canonical test shape is N = 3 agents, M = 2 obstacles. Scenarios
with fewer agents/obstacles are padded up to that shape where the test allows it, so that
they reuse the same compiled functions.
"""

from __future__ import annotations

import os
from pathlib import Path

# JAX's persistent compilation cache, shared by the test processes (pytest-xdist
# workers) and the CLI subprocesses they start (which inherit the environment): a program
# that one of them compiled is loaded, not compiled again, by the others. The folder is
# created by the run (`make test` passes one under .cache/; the default is beside the
# tests). JAX keys entries by the program and its compile options, so a stale entry is
# never used; only compiles longer than a second are stored.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(Path(__file__).resolve().parents[1] / ".cache" / "jax-tests"))

# Compiling is ~85% of the suite's time on a 2-core CPU (jax.monitoring's compile events
# against the tests' durations, issue 23), so the suite compiles for compile speed:
# * LLVM's optimisation level 0: the same optimised HLO into slower machine code ~20%
#   sooner (the tests run programs briefly);
# * XLA's CPU legacy elemental emitters (--xla_cpu_use_fusion_emitters=false) in place of
#   the default fusion emitters: one PPO update of tests/test_ppo_levers.py compiled in
#   2.5-4.6 s (3 runs) against 8.5-11.7 s (4 runs), alternating on the same loaded 2-core
#   CPU, jax 0.10.2; make test from a fresh clone went from 12 min 46 s to 8 min 29 s. Its HLO
#   passes differ a little (the gated PPO update: 15,380 HLO ops against 15,059, bytes
#   -2.2%), and the last bits of a float can differ between two programs written
#   differently that round alike under the default emitters.
# Every comparison a test makes is between programs of one run, compiled alike, except
# where a test's claim is about the code users get: the bit-for-bit identities of two
# differently written programs (tests/test_step.py, tests/test_perception.py), the
# speed gates' HLO figures and the QP audit's rates (tests/test_qp.py) compile with
# USER_CODEGEN below. Set
# XLA_FLAGS=--xla_backend_optimization_level=3 (XLA's default; `make test-slow` does) to
# run the suite on the code the library's users get: neither flag is then added.
# Appended, so flags set by hand (device counts) are kept; the CLI subprocesses the tests
# start inherit them.
os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + (
    "" if "xla_backend_optimization_level" in os.environ.get("XLA_FLAGS", "")
    else " --xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false")
# Small programs (eager ops, little jits) are ~35% of the compile time, yet storing them
# too (JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0) made a fresh-clone make test slower
# (27 min 17 s against 23 min 58 s): writing ~3,000 entries cost more than the ~1,000
# hits saved. JAX's default, only compiles over a second, stays.

import jax  # noqa: E402  (after the cache folder is set, before anything compiles)
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import settings

from jcbf.config import ControllerConfig, SolverConfig
from jcbf.model import controller, env, qp
from jcbf.scenarios import Scenario, validate_scenario

# CI draws the same hypothesis examples on every run, so a red run always reproduces;
# set HYPOTHESIS_PROFILE=explore locally to search with fresh random examples.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# The users' CPU emitters (XLA's default fusion emitters), for one program's compile:
# ``jax.jit(..., compiler_options=USER_CODEGEN)`` (the XLA_FLAGS note above).
USER_CODEGEN = {"xla_cpu_use_fusion_emitters": True}

# The canonical shape of the compiled functions.
N_AGENTS = 3
N_OBSTACLES = 2

AGENT_RADIUS = 0.15
OBSTACLE_RADIUS = 0.5


def optimised_jit(fun):
    """`fun` jitted, each of its programs compiled at XLA's default LLVM level (3), not
    the suite's 0: for a test whose time goes into running one program many times, not
    into compiling it (the geodesic field's relaxation runs 6x faster at level 3:
    0.06 s against 0.41 s a call on the 2-core CPU). One executable per argument
    shape, dtype and tree."""
    jitted = jax.jit(fun)
    executables = {}

    def call(*args):
        leaves, tree = jax.tree.flatten(args)
        key = (tree, tuple((np.shape(x), x.dtype if hasattr(x, "dtype") else np.result_type(x),
                            getattr(x, "weak_type", False)) for x in leaves))
        if key not in executables:
            executables[key] = jitted.lower(*args).compile(
                compiler_options={"xla_backend_optimization_level": 3})
        return executables[key](*args)

    return call


def make_scenario(starts, goals, obstacles=(), *, agent_radius=AGENT_RADIUS,
                  obstacle_radius=OBSTACLE_RADIUS, max_steps=50, perturb=0.0,
                  obstacle_perturb=0.0, shift=0.0, name="test") -> Scenario:
    """A validated hand-made Scenario (float64 arrays)."""
    starts = np.asarray(starts, float).reshape(-1, 2)
    obstacles = np.asarray(obstacles, float).reshape(-1, 2)
    return validate_scenario(Scenario(
        name=name, starts=starts, goals=np.asarray(goals, float).reshape(-1, 2),
        obstacles=obstacles, agent_radii=np.full(len(starts), agent_radius),
        obstacle_radii=np.full(len(obstacles), obstacle_radius), max_steps=max_steps,
        perturb=perturb, obstacle_perturb=obstacle_perturb, shift=shift,
    ))


def make_params(scenario: Scenario, solver: str = "exact", *, pad: bool = True,
                **config) -> env.EnvParams:
    """EnvParams padded to the canonical shape (unless pad=False)."""
    cfg = ControllerConfig(solver=SolverConfig(name=solver), **config)
    sizes = dict(num_agents=N_AGENTS, num_obstacles=N_OBSTACLES) if pad else {}
    return env.make_env_params(scenario, cfg, **sizes)


def make_state(params: env.EnvParams, positions, goals, obstacles, velocities=None,
               reached=None) -> env.EnvState:
    """An EnvState built by hand (float32), for controller-level tests."""
    f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))
    positions = f32(positions)
    n = positions.shape[0]
    return env.EnvState(
        positions=positions,
        velocities=jnp.zeros((n, 2), jnp.float32) if velocities is None else f32(velocities),
        goals=f32(goals), starts=positions, obstacles=f32(obstacles).reshape(-1, 2),
        reached=jnp.zeros(n, bool) if reached is None else jnp.asarray(reached, bool),
        t=jnp.zeros((), jnp.int32), done=jnp.zeros((), bool),
    )


def agent0_observation(state: env.EnvState, params: env.EnvParams) -> dict:
    """What agent 0 of a hand-built `state` would send its robot controller: its own
    state, every other real agent as a neighbour and every real obstacle (the
    controller itself drops what lies beyond sigma)."""
    p, v = np.asarray(state.positions, float), np.asarray(state.velocities, float)
    r = np.asarray(params.agent_radii, float)
    live = np.flatnonzero(np.asarray(params.agent_mask))
    obstacles = np.asarray(state.obstacles, float)
    ro = np.asarray(params.obstacle_radii, float)
    return {"position": p[0].tolist(), "velocity": v[0].tolist(),
            "goal": np.asarray(state.goals[0], float).tolist(), "radius": float(r[0]),
            "neighbours": [{"position": p[j].tolist(), "velocity": v[j].tolist(),
                            "radius": float(r[j])} for j in live if j != 0],
            "obstacles": [{"centre": obstacles[m].tolist(), "radius": float(ro[m])}
                          for m in np.flatnonzero(np.asarray(params.obstacle_mask))]}


def _controller_outputs(state, cbf_params, params):
    """What each agent computes: its QP after masking, and its control/status/slack."""
    problems = controller.agent_problems(state, cbf_params, params)
    q, a, b, mask = jax.vmap(qp.inequality_form)(problems)
    controls = controller.clf_cbf_controls(state, cbf_params, params)
    return {"q": q, "a": a, "b": b, "mask": mask, "u": controls.u, "status": controls.status,
            "delta": controls.delta}


@pytest.fixture(scope="session")
def jit_step():
    return jax.jit(env.step)


@pytest.fixture(scope="session")
def jit_reset():
    return jax.jit(env.reset)


@pytest.fixture(scope="session")
def jit_controller():
    """state, cbf_params [N, 4], params -> dict of per-agent arrays (see above)."""
    return jax.jit(_controller_outputs)


@pytest.fixture(scope="session")
def canonical_scenario() -> Scenario:
    """3 agents, 2 obstacles, moderately interacting, no perturbation."""
    return make_scenario(
        starts=[[-1.0, -1.0], [1.0, -1.2], [0.0, 1.5]],
        goals=[[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]],
        obstacles=[[0.0, 0.0], [2.0, 1.5]],
    )


def perturbed(net, seed, scale=0.3):
    """Every leaf moved by scale * N(0, 1), so that the GNN's output varies with its input
    (at initialisation the actor head is ~0 and every agent gets ~(1, 1, 1.5, 1.5))."""
    rng = np.random.default_rng(seed)
    return jax.tree.map(
        lambda x: x + jnp.asarray(scale * rng.standard_normal(x.shape), x.dtype), net)


def write_untrained_run(path, scenario, policy_config, *, step, num_envs, seed=5):
    """A run folder as jcbf.train writes it, with one checkpoint at `step` of an untrained
    runner whose weights are :func:`perturbed` (no PPO update is compiled: the
    checkpoint's format is what matters). Returns (config, host net params)."""
    import dataclasses

    from jcbf.config import PPOConfig, TrainConfig
    from jcbf.runs import checkpoint, write_run_files
    from jcbf.train.runner import build_runner

    config = dataclasses.replace(
        TrainConfig(), scenario=None, scenario_file=f"{scenario.name}.json", updates=step,
        checkpoint_every=step, eval_episodes=0,
        ppo=PPOConfig(num_envs=num_envs, num_steps=8, epochs=1, minibatches=1),
        policy=policy_config)
    write_run_files(path, config, scenario)
    runner = build_runner(config, env.make_env_params(scenario, config.controller))
    runner = runner.replace(net_params=perturbed(jax.device_get(runner.net_params), seed))
    mngr = checkpoint.manager(path)
    checkpoint.save(mngr, step, runner)
    mngr.close()
    return config, jax.device_get(runner.net_params)


def train_run(config, scenario, path):
    """(run folder, final runner, metrics rows) of jcbf.train.train on `config`: the
    trainers' module fixtures train once and share it."""
    from jcbf import train

    runner, rows = train.train(config, scenario, path, progress=False)
    return path, runner, rows


def assert_resume_is_bit_identical(config, scenario, runner, path, *, first=2):
    """Training `first` updates, then resuming to config.updates, ends at `runner` (the
    straight run's final state) bit for bit."""
    import dataclasses

    from jcbf import train

    train.train(dataclasses.replace(config, updates=first), scenario, path, progress=False)
    resumed, _ = train.train(config, scenario, path, resume=True, progress=False)
    for a, b in zip(jax.tree.leaves(runner), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
