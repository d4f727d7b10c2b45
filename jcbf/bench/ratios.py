"""The headline speed ratios of a combined benchmark report, and the report itself.

All ratios divide throughputs measured in the same process (agent-steps/s, or QPs/s for
the qp bench):

* ``rollout_vs_reference``: policy rollouts at their best E / the reference loop
  (:mod:`jcbf.bench.reference_bench`, its first backend, cvxpy); target
  :data:`ROLLOUT_TARGET`;
* ``fixed_rollout_vs_reference``: the same for fixed-CBF rollouts (exact solver);
* ``train_vs_reference``: full PPO updates at the best num_envs / the reference loop;
  target :data:`TRAIN_TARGET`;
* ``same_episode_vs_reference``: the jitted rollout of the reference's own episode (E = 1);
* ``<ratio>_<backend>``: the first two against each other reference backend (clarabel);
* ``exact_vs_osqp``: the exact solver / osqp at batch 4096 if measured, else at the
  largest batch where both ran (the qp bench first, then the env bench's rollouts).

The targets (2-core CPU) are reported against, not enforced.
"""

from __future__ import annotations

from typing import Any

from jcbf.bench.reference_bench import REFERENCE_BACKENDS

ROLLOUT_TARGET = 5_000
TRAIN_TARGET = 1_000


def speed_ratios(reference: dict | None, env_report: dict | None, train_report: dict | None,
                 qp_report: dict | None) -> dict[str, Any]:
    """The ratios above from whichever of the four reports ran (None: did not run)."""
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


def combined_report(name: str, quick: bool, scenario: str, **parts) -> dict[str, Any]:
    """The report of subcommand `name` from its parts (reference, env, train, qp; those
    that are None are left out), with the ratios and targets."""
    report = {"benchmark": name, "quick": bool(quick), "scenario": scenario}
    report.update({k: v for k, v in parts.items() if v is not None})
    report["ratios"] = speed_ratios(parts.get("reference"), parts.get("env"),
                                    parts.get("train"), parts.get("qp"))
    report["targets"] = {"rollout_vs_reference": ROLLOUT_TARGET,
                         "train_vs_reference": TRAIN_TARGET}
    return report
