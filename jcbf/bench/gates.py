"""The CI speed gates: deterministic figures of the hot programs, compared with a baseline.

Wall-clock time on a shared CI machine is noise, so the gates measure what the compiler
sees instead (``tests/test_perf_gates.py`` runs them; ``python -m jcbf.bench gates`` prints
them):

* Cost figures (:func:`gate_figures`): XLA's cost analysis and HLO size
  (:mod:`jcbf.bench.costs`) of one env step, one QP batch and one PPO update at fixed
  shapes (:data:`GATE_SHAPES`), from ``jax.jit(f).lower(...).compile()``. On one
  jax/jaxlib version they are identical on every run; :func:`compare_to_baseline` flags
  a figure that moved by more than :data:`GATE_TOLERANCE` from the committed baseline
  (``tests/data/perf_baseline.json``, :data:`BASELINE_PATH`; :func:`baseline_document`
  is its content).
* Compile counts (:func:`compile_checks`): a second call of the env rollout, the policy
  rollout and the train update with new values of the same shapes compiles nothing
  (counted by :func:`count_compiles` from jax.monitoring's backend-compile events).
"""

from __future__ import annotations

import contextlib
import json
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from jcbf import policies as policy
from jcbf import rollout, scenarios
from jcbf.bench.costs import cost_figures
from jcbf.bench.instances import FIXED_THETA, env_params, episode_keys, realistic_problems
from jcbf.bench.qp import batched_solver
from jcbf.bench.timing import aot, progress
from jcbf.bench.train import train_runner
from jcbf.common.errors import InputError
from jcbf.common.files import write_json
from jcbf.config import PolicyConfig, PPOConfig, SolverConfig
from jcbf.model import env
from jcbf.train import ppo

BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
# The committed baseline, the default of ``python -m jcbf.bench gates --baseline``.
BASELINE_PATH = Path(__file__).resolve().parents[2] / "tests" / "data" / "perf_baseline.json"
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
REFRESH_ADVICE = (f"If the change is intended, refresh the baseline with `{REFRESH_COMMAND}` "
                  "and commit tests/data/perf_baseline.json, so that the diff shows in review.")


# --- cost figures against the baseline ------------------------------------------------

def _gate_env_params() -> env.EnvParams:
    return env_params(scenarios.poc(), SolverConfig(name="exact"))


def gate_train_runner():
    """(runner, env_params) of the gated PPO update (sharded as jcbf.train does)."""
    params = _gate_env_params()
    return train_runner(params, GATE_PPO, GATE_POLICY, 0), params


def gate_figures(programs=tuple(GATE_SHAPES),
                 compiler_options: dict | None = None) -> dict[str, dict[str, float]]:
    """The deterministic figures of the gated programs (all by default): XLA cost analysis
    and HLO size, from ``jax.jit(f).lower(...).compile()`` on fixed shapes.
    `compiler_options` (XLA debug options, e.g. ``{"xla_cpu_use_fusion_emitters": True}``)
    override the process's XLA_FLAGS for these compiles: the fast test suite compiles
    with other CPU emitters, whose HLO passes differ slightly from users' (tests/conftest.py)."""
    params = _gate_env_params()
    out = {}
    if "env_step" in programs:
        keys = episode_keys(0, GATE_ENVS)
        states = jax.eval_shape(lambda k: jax.vmap(env.reset, in_axes=(0, None))(k, params),
                                keys)
        theta = jax.ShapeDtypeStruct((GATE_ENVS, params.num_agents, 4), jnp.float32)
        step = jax.vmap(env.step, in_axes=(0, 0, None))
        out["env_step"] = cost_figures(aot(step, (states, theta, params), compiler_options)[0])
    if "qp_batch" in programs:
        problems = jax.eval_shape(lambda k: realistic_problems(k, GATE_QP_BATCH),
                                  jax.random.PRNGKey(0))
        solve = batched_solver(SolverConfig(name="exact"))
        out["qp_batch"] = cost_figures(aot(solve, (problems,), compiler_options)[0])
    if "ppo_update" in programs:
        runner, params = gate_train_runner()
        if compiler_options is None:  # the process's cached executable, which the
            # compile checks below reuse
            update, _ = ppo.compile_update(runner, params, GATE_PPO, GATE_POLICY)
        else:
            update = ppo.compiled_update.lower(runner, params, GATE_PPO, GATE_POLICY).compile(
                compiler_options=compiler_options)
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


def gate_failure_message(problems: list[str]) -> str:
    """The problems, one a line, and how to refresh the baseline."""
    return "\n".join(problems + [REFRESH_ADVICE])


def baseline_document(figures: dict[str, dict[str, float]]) -> dict[str, Any]:
    """The baseline file's content for `figures`, with the versions they were made on."""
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


# --- compile counts ---------------------------------------------------------------------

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
    (rollout.compiled_policy_rollouts): second calls with new values of the same shapes
    must compile nothing and leave the jit cache as it was. For the train update (the AOT
    executable of ppo.compile_update, as jcbf.train runs it): the runner it returns must
    have the input's types (shape, dtype, weak type; an equivalent sharding), and feeding
    it back must compile nothing."""
    params = _gate_env_params()
    n, steps = GATE_ROLLOUT_ENVS, GATE_ROLLOUT_STEPS
    out = {}
    fixed = rollout.compiled_fixed_cbf_rollouts
    out["env_rollout"] = _two_calls(
        lambda k, t: fixed(k, params, t, num_steps=steps),
        lambda: (episode_keys(0, n), jnp.asarray([FIXED_THETA], jnp.float32)),
        lambda _: (episode_keys(1, n), jnp.asarray([[2.0, 0.5, 1.2, 1.8]], jnp.float32)),
        fixed._cache_size)

    def online(seed):
        net = policy.init(jax.random.PRNGKey(seed), params, GATE_POLICY)
        return policy.OnlineCBF(net_params=net, env_params=params, config=GATE_POLICY)

    pol = rollout.compiled_policy_rollouts
    out["policy_rollout"] = _two_calls(
        lambda k, o: pol(k, params, o, num_steps=steps),
        lambda: (episode_keys(0, n), online(0)),
        lambda _: (episode_keys(1, n), online(1)),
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
    """One line per compile check of :func:`compile_checks` that failed."""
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


# --- the whole gate run -----------------------------------------------------------------

def run_gates(baseline_path: str | Path, update_baseline: bool = False) -> dict[str, Any]:
    """Compute the gate figures and compile checks, then compare the figures with the
    baseline file at `baseline_path` or, with `update_baseline`, rewrite that file with
    them (keys sorted, as committed). Returns {"figures", "compile_checks", "problems",
    "baseline"}: the problems are the failed compile checks and, unless updating, the
    figures beyond the tolerance; "baseline" is the document compared with (or written)."""
    path = Path(baseline_path)
    if update_baseline and not path.parent.exists():
        raise InputError.for_field("baseline_path", f"'{path}': its directory does not exist")
    if not update_baseline and not path.exists():
        raise InputError.for_field(
            "baseline_path", f"'{path}' does not exist; create it with {REFRESH_COMMAND}")
    progress("gates: compiling the gated programs ...")
    figures = gate_figures()
    progress("gates: compile-count checks ...")
    checks = compile_checks()
    problems = compile_check_problems(checks)
    if update_baseline:
        baseline = baseline_document(figures)
        write_json(path, baseline, "baseline file", sort_keys=True)
    else:
        baseline = json.loads(path.read_text())
        for name, values in figures.items():
            problems += compare_to_baseline(name, values, baseline)
    return {"figures": figures, "compile_checks": checks, "problems": problems,
            "baseline": baseline}
