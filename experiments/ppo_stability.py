"""Keep what PPO learns (issue 24): why PPO finds narrow_passage's deconfliction and loses
it, and which training levers keep it.

    python experiments/ppo_stability.py check [--scenario narrow_passage] [--train-seed 0]
        [--updates 80] [--curve-every 5] [--seeds 20] [--out results/stability] [--quick]
    python experiments/ppo_stability.py ablation [--variants base,gamma999,...]
        [--scenarios narrow_passage] [--train-seeds 0,1,2] [--updates 80]
        [--curve-every 5] [--seeds 20] [--out results/stability] [--quick]
        [--init-from-variant base --init-updates 20 [--init-checkpoint best|last]]
    python experiments/ppo_stability.py fragility --run RUN --step N [--compare-step M]
        [--seeds 20] [--out OUT]

``check`` (the decisive check): one run of jcbf.train's defaults, checkpointed every
``--curve-every`` updates; every checkpoint plays the *search* seeds (1000..) with the
mean action and with sampled actions, and reports the gamma-discounted team return that
PPO maximises (the run's own reward, shaping included), the undiscounted return, episode
success and success. If a later checkpoint has the higher discounted return but the lower
success, the objective itself prefers what training converges to.

``fragility --run RUN --step N``: the mean action of one checkpoint with its actor's mean
head randomly perturbed (relative sizes :data:`FRAGILITY_SCALES`), on the search seeds.

``ablation``: one lever at a time (:data:`VARIANTS`), each trained with every training
seed; learning curves on the search seeds every ``--curve-every`` updates, the
``best``-on-search checkpoint (episode success, then fewer deep collisions) and the last
one, both played on the *test* seeds (0..) only for the final table, with a stability
column (last minus best success on the search seeds). With ``--init-from-variant V``
every row is fine-tuned (``TrainConfig.init_from``) from the best-on-search checkpoint of
V's run of the same training seed: the two stages' minutes add up. ``--init-checkpoint
last`` starts from V's last checkpoint instead (to go on with a run where it stopped, also
when an earlier checkpoint scored higher on the search seeds); such rows are named
ROW@last:V, and a source written ``X@last:Y`` is X fine-tuned from Y's last checkpoint.

Writes in OUT: check.json / check.md, or ablation.json / ablation.md and
<scenario>_curves.png; the reported runs' metrics.csv are copied beside them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import paper as ex
from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.config import PPOConfig, TrainConfig
from jcbf.paper.learned import (
    OBJECTIVE_METRICS,
    curve_checkpoints,
    objective_curve,
)
from jcbf.paper.runs import log, train_or_load
from jcbf.paper.seeds import split_seeds
from jcbf.plot.style import new_figure, save_png
from jcbf.rollout.causes import CAUSES
from jcbf.rollout.runner import online_episodes
from jcbf.runs import METRICS_FILE, load_policy, read_run_config
from jcbf.scenarios import get_scenario, scenario_list
from jcbf.train.es import PERTURBED

QUICK = {"updates": 2, "curve_every": 1, "seeds": 2, "max_steps": 20,
         "ppo": PPOConfig(num_envs=8, num_steps=8, epochs=1, minibatches=2)}


def base_config(scenario: str, seed: int, updates: int, curve_every: int,
                ppo: PPOConfig | None = None) -> TrainConfig:
    """jcbf.train's defaults on `scenario` (a name, or a scenario file ending in .json),
    checkpointed every `curve_every` updates."""
    where = ({"scenario": None, "scenario_file": scenario} if scenario.endswith(".json")
             else {"scenario": scenario})
    config = TrainConfig(**where, seed=seed, updates=updates, eval_episodes=0,
                         ppo=ppo or PPOConfig())
    return curve_checkpoints(config, curve_every)


def check_table(points: list[dict[str, Any]], gamma: float) -> str:
    """Markdown: one row per checkpoint, mean-action and sampled columns."""
    header = ["update"] + [f"{mode} {name}" for mode in ("mean", "sampled")
                           for name in OBJECTIVE_METRICS[:4]]
    rows = [[str(p["update"])] + [f"{p[mode][name]:.3f}" for mode in ("mean", "sampled")
                                  for name in OBJECTIVE_METRICS[:4]] for p in points]
    note = (f"Discounted: gamma = {gamma}, the run's training reward (collision penalty "
            "included), before PPO's constant reward_scale.")
    return ex.markdown_table(header, rows) + "\n\n" + note + "\n"


def verdict(points: list[dict[str, Any]], mode: str) -> dict[str, Any]:
    """The peak (best episode success) and the last checkpoint of `mode`, and whether the
    objective (discounted return) prefers the last one."""
    peak = max(points, key=lambda p: (p[mode]["episode_success"], -p["update"]))
    last = points[-1]
    return {
        "mode": mode, "peak_update": peak["update"], "last_update": last["update"],
        "peak": peak[mode], "last": last[mode],
        "objective_prefers_last": last[mode]["discounted_return"]
        > peak[mode]["discounted_return"],
        "undiscounted_prefers_last": last[mode]["return"] > peak[mode]["return"],
    }


def plot_check(points: list[dict[str, Any]], gamma: float, path: Path) -> Path:
    """The decisive check: per checkpoint, the discounted team return PPO maximises and
    episode success, mean action and sampled actions."""
    fig = new_figure((8.0, 3.0))
    left, right = fig.subplots(1, 2)
    updates = [p["update"] for p in points]
    for mode, style in (("mean", "-o"), ("sampled", "--s")):
        left.plot(updates, [p[mode]["discounted_return"] for p in points], style, ms=3,
                  label=f"{mode} action")
        right.plot(updates, [p[mode]["episode_success"] for p in points], style, ms=3,
                   label=f"{mode} action")
    left.set_title(f"discounted team return (gamma = {gamma})", fontsize=9)
    right.set_title("episode success", fontsize=9)
    for ax in (left, right):
        ax.set_xlabel("update")
        ax.legend(fontsize=7)
    right.set_ylim(-0.02, 1.02)
    return save_png(fig, path)


def run_check(args, quick: bool) -> int:
    scenario = get_scenario(args.scenario)
    updates = QUICK["updates"] if quick else args.updates
    curve_every = QUICK["curve_every"] if quick else args.curve_every
    num_seeds = QUICK["seeds"] if quick else args.seeds
    max_steps = QUICK["max_steps"] if quick else None
    search, _ = split_seeds(num_seeds)
    config = base_config(args.scenario, args.train_seed, updates, curve_every,
                         QUICK["ppo"] if quick else None)
    out = Path(args.out)
    run_dir = out / "runs" / args.scenario / "base" / f"seed{args.train_seed}"
    policy = train_or_load(config, scenario, run_dir)
    gamma = config.ppo.gamma
    log(f"objective check: {len(search)} search seeds x {updates // curve_every} "
        "checkpoints, mean and sampled actions...")
    points = objective_curve(policy, scenario, search, gamma, max_steps)
    result = {"scenario": args.scenario, "search_seeds": search, "gamma": gamma,
              "run": policy.describe(), "checkpoints": points,
              "verdict": [verdict(points, "mean"), verdict(points, "sampled")]}
    write_json(out / "check.json", ex.jsonable(result))
    write_text(out / "check.md", check_table(points, gamma))
    plot_check(points, gamma, out / "check.png")
    shutil.copyfile(run_dir / METRICS_FILE, out / f"check_{args.scenario}_metrics.csv")
    for v in result["verdict"]:
        log(f"{v['mode']}: peak at {v['peak_update']} (episode success "
            f"{v['peak']['episode_success']:.2f}, discounted {v['peak']['discounted_return']:.2f},"
            f" return {v['peak']['return']:.2f}); last {v['last_update']} "
            f"({v['last']['episode_success']:.2f}, {v['last']['discounted_return']:.2f}, "
            f"{v['last']['return']:.2f}); objective prefers last: "
            f"{v['objective_prefers_last']}")
    print(f"wrote {out / 'check.json'} and {out / 'check.md'}")
    return 0


def _ppo(**kw):
    return lambda c: dataclasses.replace(c, ppo=dataclasses.replace(c.ppo, **kw))


def _select(**kw):
    """A PPO change that needs checkpoint selection on the 20 search seeds."""
    return lambda c: _ppo(**kw)(dataclasses.replace(
        c, select_episodes=max(c.select_episodes, 20)))


def _add_output(config, name, **kw):
    """`config` whose policy also declares the output `name` (PolicyConfig.outputs)."""
    outputs = config.policy.outputs + (() if name in config.policy.outputs else (name,))
    return dataclasses.replace(config, policy=dataclasses.replace(
        config.policy, outputs=outputs, **kw))


def _controller(**kw):
    return lambda c: dataclasses.replace(c, controller=dataclasses.replace(c.controller,
                                                                           **kw))


# One lever at a time (issue 24), each a change of jcbf.train's defaults:
# name -> (what it changes, config -> config).
VARIANTS = {
    "base": ("jcbf.train's defaults", lambda c: c),
    "gamma999": ("gamma = 0.999 (a horizon of ~1000 steps, not ~100)", _ppo(gamma=0.999)),
    "gamma995": ("gamma = 0.995 (a horizon of ~200 steps)", _ppo(gamma=0.995)),
    "bonus": ("completion bonus 100 when the last agent reaches",
              _controller(completion_bonus=100.0)),
    "unfinished": ("cost 0.5 per agent-step away from the goal",
                   _controller(unfinished_cost=0.5)),
    "penalty50": ("collision penalty 50 per overlapping agent-step, not 5 (100 steps of "
                  "the unfinished cost: waiting is cheaper than pushing)",
                  _controller(collision_penalty=50.0)),
    "critic": ("running return normalisation, no value clip, the critic's own clip",
               _ppo(value_norm=True, clip_value=False, critic_max_grad_norm=0.5)),
    "hold10": ("exploration noise held for 10 steps (0.5 s)", _ppo(noise_hold=10)),
    "hold50": ("exploration noise held for 50 steps (2.5 s)", _ppo(noise_hold=50)),
    "hold500": ("exploration noise held for a whole episode (500 steps): each agent a "
                "persistent random bias", _ppo(noise_hold=500)),
    "std_low": ("initial exploration std exp(-1.5) = 0.22 in z, not exp(-0.5) = 0.61",
                lambda c: dataclasses.replace(c, policy=dataclasses.replace(
                    c.policy, init_log_std=-1.5))),
    "prio": ("tie-breaking priorities drawn at reset, prio_j - prio_i on every edge",
             lambda c: dataclasses.replace(
                 c, policy=dataclasses.replace(c.policy, priority_input=True),
                 controller=dataclasses.replace(c.controller, draw_priorities=True))),
    "guard": ("KL guard (target 0.02) and a linear learning-rate decay to 0 at the end",
              lambda c: _ppo(target_kl=0.02, lr_decay_updates=c.updates)(c)),
    "warmup": ("phase warm-up: one episode length played and discarded before training, "
               "so updates see every phase of the episodes from the start",
               _ppo(warmup=True)),
    "horizon120": ("curriculum: training episodes cut at 120 steps (the approach to the "
                   "gap), bootstrapped; selection and tests play full episodes",
                   lambda c: dataclasses.replace(c, train_max_steps=120)),
    "sync120": ("lock-step curriculum: every clock starts at 0 and training episodes are "
                "all cut at 120 steps together, so the approach to the gap is trained "
                "phase by phase, in order, every 15 updates",
                lambda c: _ppo(sync_clocks=True)(dataclasses.replace(c, train_max_steps=120))),
    "anneal": ("exploration annealed: log-std capped from -0.5 to -2.5 over the run",
               lambda c: _ppo(std_decay_updates=c.updates, final_log_std=-2.5)(c)),
    # Keeping the selected checkpoint (jcbf.train.ppo.anchor): the training loop plays
    # the 20 search seeds at every checkpoint (what the curves play) and keeps the best.
    "anchor": ("trust region around the best checkpoint on the search seeds: + 1.0 x "
               "KL(pi_best || pi) in the loss", _select(anchor_coef=1.0)),
    "anchor10": ("trust region around the best checkpoint on the search seeds: + 10 x "
                 "KL(pi_best || pi) in the loss", _select(anchor_coef=10.0)),
    "rollback": ("go on from the best checkpoint whenever one scores more than 0.1 below "
                 "it on the search seeds", _select(rollback_margin=0.1)),
    # Beyond the gains (issue 26): the policy may also steer its CLF target, and (APG,
    # reciprocal rows) split each pair's barrier decrease by learned shares. Apply them
    # after "apg" and "reciprocal" (e.g. apg+reciprocal+share+target): every step of a
    # joined variant is a valid config.
    "target": ("a learned CLF-target offset, |w| <= 0.5 m (--policy-outputs gains,target)",
               lambda c: _add_output(c, "target", target_max=0.5)),
    "target2": ("a learned CLF-target offset, |w| <= 2 m (--target-max 2)",
                lambda c: _add_output(c, "target", target_max=2.0)),
    "target4": ("a learned CLF-target offset, |w| <= 4 m (--target-max 4: more than the "
                "trap's distance to its goal, so the CLF may point the agent anywhere)",
                lambda c: _add_output(c, "target", target_max=4.0)),
    "fade1": ("the CLF-target offset switched off within 1 m of the goal, fully on from 2 m "
              "(--target-fade 1; join after a target variant)", _controller(target_fade=1.0)),
    "fade05": ("the CLF-target offset switched off within 0.5 m of the goal, fully on from "
               "1 m (--target-fade 0.5; join after a target variant): less of the way left to "
               "the paper's CLF, whose slow approach takes a lone agent 5.6 s from 0.5 m "
               "to the 0.1 m tolerance, 7.1 s from fade1's 1 m (tests/test_target.py)",
               _controller(target_fade=0.5)),
    "apg": ("APG (--algo apg) in place of PPO, its defaults (256 envs x H = 32)",
            lambda c: dataclasses.replace(c, algo="apg")),
    "apg_lr1e4": ("APG (--algo apg) with the actor's learning rate 1e-4, not 1e-3 (a "
                  "fine-tune's smaller steps)",
                  lambda c: dataclasses.replace(c, algo="apg", apg=dataclasses.replace(
                      c.apg, learning_rate=1e-4))),
    "es": ("evolution strategies (--algo es) on the mean action's episodes: 16 "
           "antithetic perturbations (sigma 0.002) x 8 common episodes per update, Adam "
           "lr 3e-4", lambda c: dataclasses.replace(c, algo="es", es=dataclasses.replace(
               c.es, learning_rate=3e-4))),
    "es_sigma02": ("ES's perturbation scale sigma 0.02, not 0.002 (join after es: wider "
                   "exploration of the head)", lambda c: dataclasses.replace(
                       c, es=dataclasses.replace(c.es, sigma=0.02))),
    "es_lr3e3": ("ES's Adam learning rate 3e-3, not es's 3e-4 (join after es: a head that "
                 "must move far, such as an offset out of a trap)",
                 lambda c: dataclasses.replace(c, es=dataclasses.replace(
                     c.es, learning_rate=3e-3))),
    "es_geodesic": ("ES's fitness measures the distance still to go around the obstacles "
                    "(--es-distance geodesic; join after es), not the straight line",
                    lambda c: dataclasses.replace(c, es=dataclasses.replace(
                        c.es, distance="geodesic"))),
    "es_grid64": ("the geodesic fitness on a 64 x 64 grid, not 128 x 128 (--es-geodesic-grid "
                  "64; join after es_geodesic): 8x less relaxation per update on a "
                  "many-agent layout", lambda c: dataclasses.replace(
                      c, es=dataclasses.replace(c.es, geodesic_grid=64))),
    "apg_gamma999": ("APG's discount gamma = 0.999 (its windows and its critic's "
                     "targets), not 0.99", lambda c: dataclasses.replace(
                         c, apg=dataclasses.replace(c.apg, gamma=0.999))),
    "reciprocal": ("reciprocal agent rows (each agent takes 1/2, no prediction)",
                   _controller(neighbour_model="reciprocal")),
    "prio_share50": ("the learned shares ordered by priority: k (prio_i - prio_j), k = 50, "
                     "added to their logit (--share-priority-gain 50; join after prio and "
                     "share)", lambda c: dataclasses.replace(c, policy=dataclasses.replace(
                         c.policy, share_priority_gain=50.0))),
    "share": ("learned pairwise shares s_ij + s_ji <= 1 in the reciprocal rows "
              "(--policy-outputs gains,share; APG or ES, joined after them; with "
              "--init-from-variant of a run without shares they start at ~1/2)",
              lambda c: _add_output(c, "share")),
}


def variant(name: str):
    """(description, config -> config) of a variant: one of VARIANTS, or several joined
    by '+' (their changes applied in turn, e.g. ``std_low+prio``)."""
    parts = name.split("+")
    for part in parts:
        if part not in VARIANTS:
            raise InputError.for_field("variants", f"unknown variant {part!r}; choose from "
                                       f"{', '.join(VARIANTS)} (or join them with +)")
    if len(parts) == 1:
        return VARIANTS[name]

    def change(config):
        for part in parts:
            config = VARIANTS[part][1](config)
        return config

    return " + ".join(VARIANTS[p][0] for p in parts), change


# The final table's columns (test seeds, mean action).
TABLE_METRICS = ("episode_success", "success", "deep_collisions", "spl", "pct_speed")


# The mark of a source taken at its last checkpoint in a row name: ROW@last:V.
LAST = "last:"
# File systems allow 255 bytes per folder name; chained rows' names grow past that.
FOLDER_BYTES = 200


def row_folder(name: str) -> str:
    """The folder of a row's or a source's runs: the name itself, or past FOLDER_BYTES
    bytes its first 120 characters, '~' and 16 hex digits of its SHA-256 (the full name
    stays in ablation.json's rows and each run's init_from)."""
    if len(name.encode()) <= FOLDER_BYTES:
        return name
    return f"{name[:120]}~{hashlib.sha256(name.encode()).hexdigest()[:16]}"


def best_point(curve: list[dict[str, Any]]) -> dict[str, Any]:
    """The best checkpoint on the search seeds: highest episode success, then fewest deep
    collisions, then the later update."""
    return max(curve, key=lambda p: (p["episode_success"], -p["deep_collisions"],
                                     p["update"]))


def stability(curve: list[dict[str, Any]], threshold: float = ex.QUALITY) -> dict[str, Any]:
    """Last minus best episode success on the search seeds, and, once the run first
    reaches `threshold`, the largest drop of a later checkpoint below the best."""
    best = best_point(curve)["episode_success"]
    first = next((k for k, p in enumerate(curve) if p["episode_success"] >= threshold), None)
    drop = (None if first is None else
            best - min(p["episode_success"] for p in curve[first:]))
    return {"last_minus_best": curve[-1]["episode_success"] - best,
            "first_reached": None if first is None else curve[first]["update"],
            "drop_after_reaching": drop}


def run_ablation(args, quick: bool) -> int:
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    for name in names:
        variant(name)  # unknown names: one line before any work
    scenarios = scenario_list(args.scenarios)
    train_seeds = [int(s) for s in args.train_seeds.split(",")] if not quick else [0]
    updates = QUICK["updates"] if quick else args.updates
    curve_every = QUICK["curve_every"] if quick else args.curve_every
    num_seeds = QUICK["seeds"] if quick else args.seeds
    max_steps = QUICK["max_steps"] if quick else None
    search, test = split_seeds(num_seeds)
    out = Path(args.out)
    source = args.init_from_variant
    if source is not None:
        for part in source.split("@"):
            try:
                variant(part.removeprefix(LAST))
            except InputError as err:
                raise err.renamed("init_from_variant") from None
    source_updates = ([updates] if quick or args.init_updates is None
                      else args.init_updates)
    from_last = args.init_checkpoint == "last" or (source or "").startswith(LAST)
    if source is not None:
        source = source.removeprefix(LAST)
    results: dict[str, Any] = {"search_seeds": search, "test_seeds": test,
                               "train_seeds": train_seeds, "updates": updates,
                               "curve_every": curve_every, "init_from_variant": source,
                               "init_updates": ((source_updates[0] if len(source_updates)
                                                 == 1 else source_updates)
                                                if source else None),
                               "init_checkpoint": (("last" if from_last else "best")
                                                   if source else None),
                               "scenarios": {}}
    lines = []
    for given in scenarios:
        scenario = (get_scenario(path=given) if given.endswith(".json")
                    else get_scenario(given))
        scenario_name = Path(given).stem if given.endswith(".json") else given
        rows, per_variant = [], {}
        for given_name in names:
            describe, change = variant(given_name)
            name = (given_name if source is None
                    else f"{given_name}@{LAST if from_last else ''}{source}")
            if source is not None:
                describe += (f" (fine-tuned from the {'last' if from_last else 'best'} "
                             f"checkpoint of {source})")
            seeds_out = []
            for seed in train_seeds:
                config = change(base_config(given, seed, updates, curve_every,
                                            QUICK["ppo"] if quick else None))
                init = None
                if source is not None:
                    init = _source_run(source, given, scenario, scenario_name, seed,
                                       source_updates, curve_every, quick, out, search,
                                       test, max_steps, from_last=from_last)
                    config = dataclasses.replace(config, init_from=init["run"],
                                                 init_step=init["update"])
                run_dir = out / "runs" / scenario_name / row_folder(name) / f"seed{seed}"
                policy = train_or_load(config, scenario, run_dir)
                curve, best, tested = _evaluate_run(policy, scenario, search, test,
                                                    max_steps)
                seeds_out.append({"train_seed": seed, "run": str(run_dir),
                                  "train_config": ex.jsonable(policy.describe()),
                                  "curve": curve, "best_on_search": best,
                                  "stability": stability(curve), "test": tested,
                                  "minutes": curve[-1]["minutes"],
                                  "env_steps": curve[-1]["env_steps"], "init": init})
                metrics_copy = (out / "metrics" / scenario_name / row_folder(name)
                                / f"seed{seed}.csv")
                metrics_copy.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(run_dir / METRICS_FILE, metrics_copy)
            per_variant[name] = {"describe": describe, "seeds": seeds_out}
            rows.append(_table_row(name, seeds_out))
            write_json(out / "ablation.json", ex.jsonable(results | {"scenarios": {
                **results["scenarios"], scenario_name: per_variant}}))
        results["scenarios"][scenario_name] = per_variant
        _plot(per_variant, out / f"{scenario_name}_curves.png", scenario_name)
        lines += [f"## {scenario_name}", "", ex.markdown_table(TABLE_HEADER, rows), ""]
    lines += [_LEGEND]
    write_json(out / "ablation.json", ex.jsonable(results))
    write_text(out / "ablation.md", "\n".join(lines) + "\n")
    print(f"wrote {out / 'ablation.json'} and {out / 'ablation.md'}")
    return 0


def _source_run(source: str, given: str, scenario, scenario_name: str, seed: int,
                updates: list[int], curve_every: int, quick: bool, out: Path, search, test,
                max_steps, from_last: bool = False) -> dict[str, Any]:
    """The run of variant `source` (trained if missing, in the same folders as its own
    row) whose best checkpoint on the *search* seeds a fine-tuned row starts from:
    {"run", "update", "minutes" and "env_steps" (up to that update), "run_minutes" and
    "run_env_steps" (the whole run, all of which choosing the best took; a chained
    source's included), "curve" (its search-seed points up to that update),
    "search_episode_success", "init" (a chained source's own, else None)}.

    A source may itself be a fine-tuned row ``X@Y``: Y's run (``updates[1:]``, the last
    count repeated if short) is trained first and X is fine-tuned from its best
    checkpoint for ``updates[0]``, in X@Y's row folder. from_last: start from the source's
    last checkpoint instead of its best (only this source's: a chained source X@Y takes
    Y's best, and Y's last when written X@last:Y)."""
    own, _, deeper = source.partition("@")
    deeper_from_last = deeper.startswith(LAST)
    deeper = deeper.removeprefix(LAST)
    _, change = variant(own)
    config = change(base_config(given, seed, updates[0], curve_every,
                                QUICK["ppo"] if quick else None))
    init = None
    if deeper:
        init = _source_run(deeper, given, scenario, scenario_name, seed,
                           updates[1:] or updates[-1:], curve_every, quick, out, search,
                           test, max_steps, from_last=deeper_from_last)
        config = dataclasses.replace(config, init_from=init["run"], init_step=init["update"])
    run_dir = out / "runs" / scenario_name / row_folder(source) / f"seed{seed}"
    policy = train_or_load(config, scenario, run_dir)
    curve, best, _ = _evaluate_run(policy, scenario, search, test, max_steps)
    if from_last:
        best = curve[-1]
    upto = next(p for p in curve if p["update"] == best["update"])
    before = 0.0 if init is None else init["run_minutes"]
    steps_before = 0 if init is None else init["run_env_steps"]
    return {"run": str(run_dir), "update": int(best["update"]),
            "minutes": upto["minutes"], "env_steps": upto["env_steps"],
            "run_minutes": curve[-1]["minutes"] + before,
            "run_env_steps": curve[-1]["env_steps"] + steps_before,
            "curve": [p for p in curve if p["update"] <= best["update"]],
            "search_episode_success": best["episode_success"], "init": init}


EVAL_CACHE = "stability_eval.json"


def _evaluate_run(policy, scenario, search, test, max_steps):
    """(learning curve on the search seeds, best point, best/last test means) of a
    finished run, cached in the run folder (keyed by the seeds and the episode cap)."""
    key = {"search": list(search), "test": list(test), "max_steps": max_steps,
           "step": policy.step}
    cache = policy.run_dir / EVAL_CACHE
    saved = json.loads(cache.read_text()) if cache.exists() else {}
    if saved.get("key") == key:
        curve, best = saved["curve"], saved["best"]
        if all("causes" in t for t in saved["tested"].values()):
            return curve, best, saved["tested"]
        # A cache written before the failure causes were counted: the search curve is
        # still good, only the two test evaluations are played again.
    else:
        curve = ex.learned.learning_curve(policy, scenario, search, max_steps)
        best = best_point(curve)
    tested = {}
    for which, step in (("best", best["update"]), ("last", curve[-1]["update"])):
        loaded = ex.learned.checkpoint_policy(policy, step)
        ev = ex.evaluate_online(loaded, scenario, test, max_steps)
        tested[which] = {"update": step,
                         **{m: float(np.mean(ev.metrics[m])) for m in TABLE_METRICS},
                         "causes": episode_causes(ev.metrics)}
    write_json(cache, ex.jsonable({"key": key, "curve": curve, "best": best,
                                   "tested": tested}))
    return curve, best, tested


def episode_causes(per_episode: dict[str, Any]) -> dict[str, int]:
    """How many agents of all the test episodes ended for each failure cause
    (:data:`jcbf.rollout.causes.CAUSES`, from the rollout's ``cause_<name>`` counts)."""
    return {name: int(np.sum(per_episode[f"cause_{name}"])) for name in CAUSES}


def causes_cell(seeds_out: list[dict[str, Any]], which: str = "last") -> str:
    """The failure causes of a row's `which` checkpoints, summed over its training seeds
    and test episodes, largest first: "trapped 20, blocked 3" (agents), "none" when every
    agent reached, "n/a" for runs evaluated before the causes were counted."""
    if not all("causes" in s["test"][which] for s in seeds_out):
        return "n/a"
    total = {name: sum(s["test"][which]["causes"][name] for s in seeds_out)
             for name in CAUSES if name != "reached"}
    shown = sorted(((n, c) for n, c in total.items() if c), key=lambda nc: -nc[1])
    return ", ".join(f"{n} {c}" for n, c in shown) or "none"


TABLE_HEADER = ["variant", "best: episode success", "best: deep coll.", "last: episode success",
                "last: deep coll.", "last: SPL", "last: PCTSpeed", "stability (search)",
                "minutes", "last: failure causes (agents)"]
_LEGEND = ("Test seeds 0..S-1, mean action, mean +- std over the training seeds. *best*: "
           "the checkpoint with the highest episode success on the search seeds (then "
           "fewer deep collisions); *last*: the final checkpoint. Stability: last minus "
           "best episode success on the search seeds. Minutes: the updates only (a fine-tuned "
           "row ROW@V: its own plus the whole of V's run, which choosing V's best took). "
           "Failure causes: the agents of every training seed's test episodes that did "
           "not reach, by jcbf.rollout.causes' taxonomy.")


def _mean_std(values) -> str:
    values = np.asarray(values, np.float64)
    std = values.std(ddof=1) if len(values) > 1 else 0.0
    return f"{values.mean():.2f} ± {std:.2f}"


def _table_row(name: str, seeds_out: list[dict[str, Any]]) -> list[str]:
    pick = lambda which, m: [s["test"][which][m] for s in seeds_out]
    return [name, _mean_std(pick("best", "episode_success")),
            _mean_std(pick("best", "deep_collisions")),
            _mean_std(pick("last", "episode_success")),
            _mean_std(pick("last", "deep_collisions")), _mean_std(pick("last", "spl")),
            _mean_std(pick("last", "pct_speed")),
            _mean_std([s["stability"]["last_minus_best"] for s in seeds_out]),
            _mean_std([s["minutes"] + (s["init"]["run_minutes"] if s.get("init") else 0.0)
                       for s in seeds_out]),
            causes_cell(seeds_out)]


def _plot(per_variant: dict[str, Any], path: Path, title: str) -> None:
    """Search-seed episode success against updates: one panel per variant, one line per
    training seed."""
    cols = min(len(per_variant), 5)
    rows = -(-len(per_variant) // cols)
    # At least 5 in wide, so that one panel still has room for the title.
    fig = new_figure((max(3.0 * cols, 5.0), 2.6 * rows + 0.4))
    axes = np.atleast_1d(fig.subplots(rows, cols, sharey=True, squeeze=False)).ravel()
    for ax in axes[len(per_variant):]:
        ax.set_visible(False)
    for ax, (name, entry) in zip(axes[: len(per_variant)], per_variant.items(), strict=True):
        for k, seed in enumerate(entry["seeds"]):
            init = seed.get("init")
            start = 0 if not init else init["update"]
            if init:  # the source run up to its best, then the fine-tune from there
                ax.plot([p["update"] for p in init["curve"]],
                        [p["episode_success"] for p in init["curve"]], ls=":", marker="o",
                        ms=2, color=f"C{k}")
                ax.axvline(start, color="0.6", lw=0.6)
            first = [init["search_episode_success"]] if init else []
            ax.plot([start] * bool(init) + [start + p["update"] for p in seed["curve"]],
                    first + [p["episode_success"] for p in seed["curve"]], marker="o", ms=2,
                    color=f"C{k}", label=f"seed {seed['train_seed']}")
        ax.axhline(ex.QUALITY, color="k", ls="--", lw=0.7)
        ax.set_title(name, fontsize=9)
        # A fine-tuned row: dotted, the source run up to its best (grey line), then on.
        ax.set_xlabel("update (dotted: source run)" if entry["seeds"][0].get("init")
                      else "update")
        ax.set_ylim(-0.02, 1.02)
    for ax in axes[::cols]:
        ax.set_ylabel("episode success\n(search seeds)", fontsize=8)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{title}\none panel per variant, one line per training seed", fontsize=9)
    save_png(fig, path)


# The fragility probe's perturbation sizes (relative to each weight array's std) and draws.
FRAGILITY_SCALES = (0.001, 0.003, 0.01, 0.03)
FRAGILITY_DRAWS = 4


def run_fragility(args, quick: bool) -> int:
    """Is a checkpoint's mean-action controller a knife-edge in parameter space? Random
    Gaussian perturbations of its actor's mean head (each weight array's noise scaled by
    that array's std) played on the search seeds: if small random moves keep the score
    while training's moves destroy it, training's direction is what leaves it."""
    if args.run is None or args.step is None:
        raise InputError("fragility needs --run RUN --step N")
    run_dir = Path(args.run)
    net, policy_config, step = load_policy(run_dir, args.step)
    config = read_run_config(run_dir)
    scenario = get_scenario(path=str(run_dir / "scenario.json"))
    params = ex.experiment_env_params(scenario, config.controller,
                                      QUICK["max_steps"] if quick else None)
    search, _ = split_seeds(QUICK["seeds"] if quick else args.seeds)

    def score(net_params):
        _, per_episode = jax.device_get(online_episodes(net_params, policy_config, params,
                                                        search))
        return {m: float(np.mean(per_episode[m])) for m in ("episode_success",
                                                             "deep_collisions")}

    out = {"run": str(run_dir), "step": int(step), "search_seeds": search,
           "unperturbed": score(net), "perturbed": {}}
    key = jax.random.PRNGKey(0)
    head = {k: v for k, v in net["params"].items() if k in PERTURBED}
    leaves, tree = jax.tree.flatten(head)
    if args.compare_step is not None:  # how far training moved the same weights
        other, _, _ = load_policy(run_dir, args.compare_step)
        later = jax.tree.leaves({k: other["params"][k] for k in head})
        moves = [float(np.sqrt(np.mean((np.asarray(b) - np.asarray(a)) ** 2))
                       / np.std(np.asarray(a)))
                 for a, b in zip(leaves, later, strict=True)
                 if np.size(a) > 1 and np.std(np.asarray(a)) > 0]
        out["moved_to"] = {"step": args.compare_step, "score": score(other),
                           "relative_rms_move_median": float(np.median(moves)),
                           "relative_rms_move_max": float(np.max(moves))}
        log(f"step {step} -> {args.compare_step}: rms move / array std median "
            f"{np.median(moves):.3f}, max {np.max(moves):.3f}")
    for scale in FRAGILITY_SCALES[:1] if quick else FRAGILITY_SCALES:
        draws = []
        for _ in range(1 if quick else FRAGILITY_DRAWS):
            key, sub = jax.random.split(key)
            noise = [scale * jnp.std(x) * jax.random.normal(k, x.shape)
                     for x, k in zip(leaves, jax.random.split(sub, len(leaves)), strict=True)]
            moved = jax.tree.unflatten(tree, [x + d for x, d in zip(leaves, noise,
                                                                    strict=True)])
            draws.append(score({**net, "params": {**net["params"], **moved}}))
        out["perturbed"][str(scale)] = draws
        log(f"relative noise {scale:g}: episode success "
            f"{[round(d['episode_success'], 2) for d in draws]}")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    write_json(Path(args.out) / "fragility.json", out)
    print(f"wrote {Path(args.out) / 'fragility.json'}")
    return 0


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/ppo_stability.py",
                    description=__doc__.split("\n\n")[0])
    parser.add_argument("what", choices=("check", "ablation", "fragility"))
    parser.add_argument("--run", help="fragility: the run folder")
    parser.add_argument("--step", type=int, help="fragility: its checkpoint")
    parser.add_argument("--compare-step", type=int,
                        help="fragility: also how far training moved the weights from "
                             "--step to this checkpoint (rms / each array's std)")
    parser.add_argument("--scenario", default="narrow_passage", help="check's scenario")
    parser.add_argument("--train-seed", type=int, default=0, help="check's training seed")
    parser.add_argument("--variants", default=",".join(VARIANTS),
                        help=f"ablation rows, from: {', '.join(VARIANTS)}; a+b combines")
    parser.add_argument("--scenarios", default="narrow_passage", help="ablation scenarios")
    parser.add_argument("--train-seeds", default="0,1,2", help="ablation training seeds")
    parser.add_argument("--updates", type=int, default=80)
    parser.add_argument("--curve-every", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=20,
                        help="search seeds 1000.. (and test seeds 0..) per evaluation")
    parser.add_argument("--init-from-variant", metavar="V",
                        help="ablation: fine-tune every row from the best checkpoint (on "
                             "the search seeds) of variant V's run of the same seed, "
                             "trained first when missing; rows are named ROW@V; V may "
                             "itself be fine-tuned, X@Y")
    parser.add_argument("--init-updates", metavar="N[,N...]",
                        help="updates of --init-from-variant's runs (default --updates); "
                             "for V = X@Y, X's then Y's (40,20)")
    parser.add_argument("--init-checkpoint", choices=("best", "last"), default="best",
                        help="which checkpoint of --init-from-variant's run the rows start "
                             "from: its best on the search seeds (default) or its last "
                             "(rows ROW@last:V; inside V, X@last:Y takes Y's last)")
    parser.add_argument("--out", default="results/stability")
    parser.add_argument("--quick", action="store_true", help="smoke test: tiny everything")
    args = parser.parse_args(argv)
    if args.init_updates is not None:
        try:
            args.init_updates = [int(n) for n in args.init_updates.split(",")]
        except ValueError:
            raise InputError.for_field("init-updates", "must be whole numbers joined by ',', "
                                       f"got {args.init_updates!r}") from None
        if min(args.init_updates) < 1:
            raise InputError.for_field("init-updates", "must be >= 1")
    for name in ("updates", "curve_every", "seeds"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise InputError.for_field(name.replace("_", "-"), "must be >= 1")
    if args.what == "ablation":
        return run_ablation(args, args.quick)
    if args.what == "fragility":
        return run_fragility(args, args.quick)
    return run_check(args, args.quick)


if __name__ == "__main__":
    raise SystemExit(main())
