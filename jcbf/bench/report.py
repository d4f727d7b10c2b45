"""The readable text of the benchmark reports: one table per bench, the ratios and the
machine line (the JSON report holds the same figures and more).

* :func:`qp_table`: the ``qp`` bench (:mod:`jcbf.bench.qp`);
* :func:`bench_table`: a combined report (:func:`jcbf.bench.ratios.combined_report`:
  reference, env, train, qp, ratios);
* :func:`gates_table`: the speed gates (:func:`jcbf.bench.gates.run_gates`), with a
  ``FAIL`` line per problem.
"""

from __future__ import annotations

import math
from typing import Any

from jcbf.bench.gates import GATE_FIGURES, REFRESH_ADVICE
from jcbf.bench.reference_bench import REFERENCE_BACKENDS


def _si(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{unit}"
    return f"{x:.3g}"


def _times(ratio: float) -> str:
    return f"{ratio:,.0f}x" if ratio >= 10 else f"{ratio:.2g}x"


def machine_line(m: dict[str, Any]) -> str:
    """One line on the machine of :func:`jcbf.bench.timing.machine_info`."""
    return (f"machine: {m['cpu_count']} x {m['cpu']}, jax {m['jax_version']} "
            f"({m['jax_backend']}, {m['device']}), load average at start "
            f"{m.get('load_average_1min_at_start', '?')}")


def qp_table(report: dict[str, Any]) -> str:
    """The qp bench's report as a table: a row per solver and batch."""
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
        lines.append(machine_line(report["machine"]))
    return "\n".join(lines)


def _reference_lines(ref: dict[str, Any]) -> list[str]:
    lines = ["== reference: NumPy/Python loop, one QP per agent per step =="]
    for backend, row in ref.get("backends", {REFERENCE_BACKENDS[0]: ref}).items():
        lines.append(
            f"{backend:<9} {ref['envs']} env x {ref['steps']} steps x {ref['agents']} "
            f"agents: {_si(row['agent_steps_per_s'])} agent-steps/s; max |u - "
            f"u_env.step| = {row['max_abs_du_vs_env_step']:.1e} m/s (at env.step's "
            f"states {row['max_abs_du_vs_env_step_open_loop']:.1e}), statuses agree: "
            f"{row['solved_status_agrees']}; jcbf on the same episode (E = 1): "
            f"{_times(row['jax_same_episode_vs_reference'])}")
    return lines + [f"jcbf on the same episode (E = 1, jitted): "
                    f"{_si(ref['jax_same_episode']['agent_steps_per_s'])} agent-steps/s; "
                    f"'vs ref' below is against {REFERENCE_BACKENDS[0]}", ""]


def _env_lines(env_report: dict[str, Any], ref: dict[str, Any] | None) -> list[str]:
    lines = ["== env: rollouts on " + env_report["scenario"]
             + " (agent-steps/s after warm-up; compile apart) ==",
             f"{'kind':<11}{'solver':<7}{'E':>6}{'steps':>6}{'agent-steps/s':>15}"
             f"{'s/call':>10}{'cpu/wall':>9}{'compile s':>10}{'vs ref':>10}"
             f"{'infeasible':>11}"]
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
    return lines + [""]


def _train_lines(train_report: dict[str, Any], ref: dict[str, Any] | None) -> list[str]:
    lines = ["== train: full PPO updates (rollout + GAE + epochs x minibatches) ==",
             f"{'E':>6}{'T':>5}{'epochs':>7}{'mb':>4}{'agent-steps/upd':>16}"
             f"{'s/update':>10}{'agent-steps/s':>15}{'compile s':>10}{'vs ref':>10}"]
    for r in train_report["rows"]:
        vs = _times(r['agent_steps_per_s'] / ref['agent_steps_per_s']) if ref else "-"
        lines.append(f"{r['num_envs']:>6}{r['num_steps']:>5}{r['epochs']:>7}"
                     f"{r['minibatches']:>4}{r['agent_steps_per_update']:>16,}"
                     f"{r['seconds_per_call']:>10.3g}{_si(r['agent_steps_per_s']):>15}"
                     f"{r['compile_s']:>10.2f}{vs:>10}")
    for r in train_report["rows"]:
        a = r.get("arithmetic")
        if a is not None:
            lines.append(f"arithmetic at E = {r['num_envs']} x T = {r['num_steps']}: "
                         f"{_si(a['update_flops']['update'])}flop per update, "
                         f"{_si(a['achieved_flops_per_s'])}flop/s achieved vs "
                         f"{_si(a['matmul_flops_per_s'])}flop/s for a {a['matmul_size']}^2 "
                         f"matmul: {100 * a['share_of_matmul']:.1f} % of this machine's "
                         "dense arithmetic")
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
    return lines + [""]


def _ratio_lines(ratios: dict[str, Any]) -> list[str]:
    lines = ["== ratios =="]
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
    return lines


def bench_table(report: dict[str, Any]) -> str:
    """A combined report (reference, env, train, qp, ratios, machine) as text."""
    lines: list[str] = []
    ref = report.get("reference")
    if ref is not None:
        lines += _reference_lines(ref)
    if report.get("env") is not None:
        lines += _env_lines(report["env"], ref)
    if report.get("train") is not None:
        lines += _train_lines(report["train"], ref)
    if report.get("qp") is not None:
        lines += ["== qp: batched QP solvers ==", qp_table(report["qp"]), ""]
    ratios = report.get("ratios", {})
    if ratios:
        lines += _ratio_lines(ratios)
    if "machine" in report:
        lines.append(machine_line(report["machine"]))
    return "\n".join(lines)


def gates_table(result: dict[str, Any], updated: bool) -> str:
    """The gate figures against the baseline, the compile counts, a ``FAIL`` line per
    problem and, when something failed against an unchanged baseline, how to refresh it."""
    baseline = result["baseline"]
    lines = [f"{'program':<12}{'figure':<17}{'baseline':>16}{'now':>16}{'change':>9}"]
    for name, values in result["figures"].items():
        for figure in GATE_FIGURES:
            old = baseline["figures"].get(name, {}).get(figure)
            new = values[figure]
            change = "-" if old is None else f"{(new - old) / max(abs(old), 1.0):+.1%}"
            old_text = "-" if old is None else f"{old:,.0f}"
            lines.append(f"{name:<12}{figure:<17}{old_text:>16}{new:>16,.0f}{change:>9}")
    for name, c in result["compile_checks"].items():
        lines.append(f"compiles {name}: first call {c['first_call_compiles']}, second call "
                     f"{c['second_call_compiles']}")
    lines += [f"FAIL {p}" for p in result["problems"]]
    if result["problems"] and not updated:
        lines.append(REFRESH_ADVICE)
    return "\n".join(lines)
