"""CI speed gates that do not flake (DESIGN 6): deterministic figures, not timings.

* XLA's cost analysis (flops, transcendentals, bytes accessed) and the optimised-HLO
  instruction count of three fixed programs -- one vmapped env step, one exact-solver QP
  batch, one PPO update at a tiny config (shapes in ``jcbf.bench.gates.GATE_SHAPES``) --
  against the committed ``tests/data/perf_baseline.json``, within
  ``jcbf.bench.gates.GATE_TOLERANCE`` (10% relative). With one jax/jaxlib version these
  figures are identical on every run, so the band never flakes; it lets harmless
  refactors and small XLA fusion changes through, while an extra solve or forward pass,
  a float64 leak or a bigger batch moves them more.
* Compile counts: a second call of the env rollout, the policy rollout and the train
  update with new values of the same shapes compiles nothing.

When a change to these figures is intended, refresh the baseline and commit the diff::

    python -m jcbf.bench gates --update-baseline      # or: make perf-baseline
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest
from conftest import USER_CODEGEN

from jcbf.bench import gates

BASELINE_FILE = Path(__file__).parent / "data" / "perf_baseline.json"


@pytest.fixture(scope="module")
def baseline():
    if not BASELINE_FILE.exists():
        pytest.fail(f"{BASELINE_FILE} is missing; create it with {gates.REFRESH_COMMAND}")
    data = json.loads(BASELINE_FILE.read_text())
    if jax.default_backend() != data["backend"]:
        pytest.skip(f"the baseline is for the {data['backend']} backend, this run is on "
                    f"{jax.default_backend()}")
    if platform.machine() != data.get("machine_arch", platform.machine()):
        pytest.skip(f"the baseline was made on {data['machine_arch']}, this is "
                    f"{platform.machine()} (XLA's CPU pipeline may differ)")
    return data


@pytest.fixture(scope="module")
def figures(baseline):
    # The users' CPU emitters: the baseline's figures are theirs (tests/conftest.py).
    return gates.gate_figures(compiler_options=USER_CODEGEN)


@pytest.fixture(scope="module")
def checks():
    return gates.compile_checks()


def test_baseline_covers_the_gated_programs(baseline):
    assert set(baseline["figures"]) == set(gates.GATE_SHAPES), (
        f"the baseline's programs differ from jcbf.bench.gates.GATE_SHAPES; refresh it with "
        f"{gates.REFRESH_COMMAND}")
    assert baseline["tolerance"] == gates.GATE_TOLERANCE


@pytest.mark.parametrize("program", sorted(gates.GATE_SHAPES))
def test_cost_figures_match_baseline(figures, baseline, program):
    problems = gates.compare_to_baseline(program, figures[program], baseline)
    assert not problems, gates.gate_failure_message(problems)


def test_cost_figures_are_deterministic(figures):
    """Compiling the same program again gives the same figures exactly (why the gate
    cannot flake); the env step is the cheapest of the three to compile again."""
    again = gates.gate_figures(programs=("env_step", "qp_batch"),
                               compiler_options=USER_CODEGEN)
    for program, values in again.items():
        assert values == figures[program], program


def test_compare_names_the_figure_and_the_refresh_command():
    baseline = {"figures": {"p": {f: 100.0 for f in gates.GATE_FIGURES}}, "tolerance": 0.1,
                "jax_version": jax.__version__, "backend": jax.default_backend()}
    assert gates.compare_to_baseline("p", {f: 105.0 for f in gates.GATE_FIGURES},
                                     baseline) == []
    now = {**{f: 100.0 for f in gates.GATE_FIGURES}, "flops": 120.0}
    (message,) = gates.compare_to_baseline("p", now, baseline)
    assert "p.flops changed by +20.0% (baseline 100, now 120; tolerance 10%" in message
    assert "--update-baseline" in gates.gate_failure_message([message])
    assert gates.compare_to_baseline("q", now, baseline)[0].startswith("q: not in the baseline")


def test_compile_counter_sees_compilations():
    # A constant drawn per run (a repeat is about one chance in a million), so the program
    # is not in the persistent cache (a hit counts no compile) even if it took over the
    # cache's one-second threshold to compile on a loaded machine.
    fresh = float(time.time_ns() % 1_000_003)
    with gates.count_compiles() as counted:
        jax.jit(lambda x: x * fresh + 1)(jnp.ones(7))
    assert counted["count"] >= 1
    with gates.count_compiles() as counted:
        pass
    assert counted["count"] == 0


@pytest.mark.parametrize("name", ["env_rollout", "policy_rollout", "train_update"])
def test_second_call_does_not_recompile(checks, name):
    problems = gates.compile_check_problems({name: checks[name]})
    assert not problems, "\n".join(problems)


def test_first_rollout_call_compiled(checks):
    """The counters are live: each jitted rollout holds a compiled program after its first
    call, and a first call that grew the jit cache was seen compiling (the cache does not
    grow when an earlier test in the process compiled the same shapes)."""
    for name in ("env_rollout", "policy_rollout"):
        c = checks[name]
        assert c["cache_size_after_first"] >= 1, name
        if c["cache_size_after_first"] > c["cache_size_before"]:
            assert c["first_call_compiles"] >= 1, name
