"""``python -m jcbf.train``: training of the GNN CBF-tuning policy, by PPO (default) or by
analytic policy gradients through the environment and the QP (``--algo apg``).

::

    python -m jcbf.train (--scenario NAME | --scenario-file F) --out RUN_DIR \
        [--agents N --obstacles M [--layout-seed S] [--goal-distance L] \
         [--layout-perturb P]  (with --scenario random)] \
        [--num-envs E] [--num-steps T] [--updates U] [--seed S] [--solver exact|osqp] \
        [--checkpoint-every K] [--eval-episodes N] [--select-episodes S] \
        [--learning-rate LR] \
        [--epochs K] [--minibatches B] [--objective team|individual] \
        [--truncation bootstrap|cut] [--neighbour-model velocity|reciprocal] \
        [--collision-penalty C] [--paper-features] [--no-progress] [--resume] [--distributed] \
        [--aggregation sum|mean|attention] [--algo ppo|apg|es] [--horizon H] \
        [--population P --es-episodes K --es-sigma S] \
        [--es-distance straight|geodesic] [--es-geodesic-grid G]  (with --algo es) \
        [--gamma G] [--ent-coef C] [--completion-bonus B] [--unfinished-cost C] \
        [--value-clip on|off] [--value-norm on|off] [--critic-max-grad-norm G] \
        [--critic-learning-rate LR] [--target-kl KL] [--lr-decay-updates U] \
        [--noise-hold K] [--state-std] [--priorities] \
        [--anchor-coef C] [--rollback-margin M]  (with --select-episodes) \
        [--init-from RUN [--init-step best|last|N]] \
        [--qp-rows KA,KO [--neighbour-backend dense|cells] [--cell-capacity C]]

writes the run folder of :mod:`jcbf.runs`. ``--resume`` continues from the
newest readable checkpoint with the saved config and RNG stream; only ``--updates`` (to
extend a run) and ``--no-progress`` may differ on resume. ``--init-from`` fine-tunes:
the new run starts from another run's network (its best checkpoint unless
``--init-step`` says otherwise), with fresh optimisers, environments and RNG stream.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax

from jcbf import runs as run_folder
from jcbf.cli.common import (
    Parser,
    add_qp_rows_arguments,
    add_random_layout_arguments,
    cli_main,
    controller_overrides_from_args,
    default_cap,
    parse_perception,
    parse_step,
    scenario_name_from_args,
)
from jcbf.common.errors import InputError
from jcbf.common.files import check_writable
from jcbf.common.validate import check_number
from jcbf.config import (
    AGGREGATIONS,
    ALGOS,
    ES_DISTANCES,
    NEIGHBOUR_MODELS,
    OBJECTIVES,
    SOLVERS,
    TRAIN_COLLISION_PENALTY,
    PPOConfig,
    SolverConfig,
    TrainConfig,
)
from jcbf.evaluate import headline_means
from jcbf.runs import config_differences
from jcbf.scenarios import get_scenario
from jcbf.scenarios.named import SCENARIO_NAMES_HELP
from jcbf.train.loop import check_devices, train
from jcbf.train.runner import resolve_init_step

# Library fields whose flag is not simply --field-name.
FLAGS = {"bootstrap_truncation": "--truncation", "clip_value": "--value-clip",
         "outputs": "--policy-outputs", "episodes": "--es-episodes", "sigma": "--es-sigma",
         "distance": "--es-distance", "geodesic_grid": "--es-geodesic-grid"}
# --truncation's choices -> PPOConfig.bootstrap_truncation.
TRUNCATIONS = {"bootstrap": True, "cut": False}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="python -m jcbf.train",
        description="Train the GNN CBF-tuning policy with PPO (one compiled update).")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--scenario", metavar="NAME",
                       help=f"named scenario (default poc): {SCENARIO_NAMES_HELP}; or "
                            "random with --agents and --obstacles")
    group.add_argument("--scenario-file", metavar="PATH", help="scenario JSON file")
    add_random_layout_arguments(parser)
    parser.add_argument("--out", required=True, help="run folder")
    ppo, base = PPOConfig(), TrainConfig()
    parser.add_argument("--num-envs", type=int,
                        help=f"parallel environments E (default {base.ppo.num_envs})")
    parser.add_argument("--num-steps", type=int,
                        help=f"rollout steps per update T (default {base.ppo.num_steps})")
    parser.add_argument("--epochs", type=int, help=f"PPO epochs per update (default "
                                                   f"{ppo.epochs})")
    parser.add_argument("--minibatches", type=int,
                        help=f"minibatches per epoch (default {ppo.minibatches})")
    parser.add_argument("--objective", choices=OBJECTIVES,
                        help="what PPO maximises: team (the paper's team return, team "
                             "critic) or individual (each agent's return and critic; "
                             f"default {base.objective})")
    parser.add_argument("--truncation", choices=TRUNCATIONS,
                        help="a return cut by the time cap: bootstrap from the critic "
                             "(default) or cut (treated as ending)")
    parser.add_argument("--updates", type=int, help="PPO updates in total (default 150)")
    parser.add_argument("--seed", type=int, help="training seed (default 0)")
    parser.add_argument("--solver", choices=SOLVERS, help="QP solver (default exact)")
    parser.add_argument("--checkpoint-every", type=int, help="updates between checkpoints")
    parser.add_argument("--eval-episodes", type=int, help="evaluation episodes at the end")
    parser.add_argument("--select-episodes", type=int,
                        help="every checkpoint plays this many held-out seeds (1000..) and "
                             "the run records its best and last (default 0: no selection)")
    parser.add_argument("--learning-rate", type=float, help="Adam learning rate")
    parser.add_argument("--neighbour-model", choices=NEIGHBOUR_MODELS,
                        help="agent CBF rows: velocity (DESIGN, default) or reciprocal "
                             "(half responsibility, README Safety)")
    parser.add_argument("--collision-penalty", type=float,
                        help="reward shaping per colliding agent-step (default "
                             f"{TRAIN_COLLISION_PENALTY:g}; 0 = the paper's reward)")
    parser.add_argument("--paper-features", action="store_true", default=None,
                        help="paper-exact GNN inputs: no ego features, relative states only")
    parser.add_argument("--aggregation", choices=AGGREGATIONS,
                        help="GNN pooling over neighbours: sum (the paper's, default), mean "
                             "or attention (density invariant; jcbf.policies.gnn)")
    parser.add_argument("--perception", metavar="LEVELS",
                        help="train under this sensing: noise=0.01,delay=2 (keys noise, "
                             "velocity_noise, delay, drop, fallback, margin), or several "
                             "levels separated by ';' mixed in each batch (default perfect)")
    parser.add_argument("--policy-outputs", metavar="gains[,margin][,target][,share]",
                        help="what the GNN outputs per agent: gains (the paper's, default); "
                             "margin adds a learned radius margin in [0, --margin-max] m "
                             "for the agent's own QP rows; target a learned offset, at most "
                             "--target-max m long, of the point its CLF row steers to; "
                             "share learned pairwise shares s_ij + s_ji <= 1 of the "
                             "reciprocal rows (with --algo apg --neighbour-model reciprocal)")
    parser.add_argument("--margin-max", type=float,
                        help="bound of the learned margin in metres (default "
                             f"{base.policy.margin_max:g})")
    parser.add_argument("--target-max", type=float,
                        help="bound of the learned CLF-target offset in metres (default "
                             f"{base.policy.target_max:g})")
    parser.add_argument("--share-priority-gain", type=float,
                        help="k >= 0: the learned shares' logit also carries "
                             "k (prio_i - prio_j), the lower priority yielding (with "
                             "--policy-outputs ...,share and --priorities; default 0)")
    parser.add_argument("--target-fade", type=float,
                        help="within this many metres of its goal the learned CLF-target "
                             "offset is off (ramping in fully by twice that; default 0: "
                             "never faded)")
    levers = parser.add_argument_group(
        "PPO training levers (README, Training; each default keeps the paper's trainer)")
    levers.add_argument("--gamma", type=float, help=f"discount (default {ppo.gamma})")
    levers.add_argument("--ent-coef", type=float,
                        help=f"entropy coefficient (default {ppo.ent_coef:g})")
    levers.add_argument("--completion-bonus", type=float,
                        help="team reward when the last agent reaches (default 0)")
    levers.add_argument("--unfinished-cost", type=float,
                        help="reward cost per agent-step away from the goal (default 0)")
    levers.add_argument("--value-clip", choices=("on", "off"),
                        help="clip the value loss at --clip-eps (default on)")
    levers.add_argument("--value-norm", choices=("on", "off"),
                        help="critic targets standardised by running return statistics "
                             "(default off)")
    levers.add_argument("--critic-max-grad-norm", type=float,
                        help="the critic's own gradient clip (default: one global clip)")
    levers.add_argument("--critic-learning-rate", type=float,
                        help="the critic's own learning rate (default: --learning-rate)")
    levers.add_argument("--target-kl", type=float,
                        help="KL guard: stop an update's minibatches past 1.5 x this")
    levers.add_argument("--lr-decay-updates", type=int,
                        help="decay the learning rate linearly to 0 over this many updates")
    levers.add_argument("--state-std", action="store_true", default=None,
                        help="state-dependent exploration std (a per-agent offset)")
    levers.add_argument("--priorities", action="store_true", default=None,
                        help="robots draw a priority at reset and broadcast it; the policy "
                             "sees prio_j - prio_i on each neighbour (tie-breaking)")
    levers.add_argument("--noise-hold", type=int,
                        help="hold each exploration draw for this many steps (default 1)")
    levers.add_argument("--std-decay-updates", type=int,
                        help="anneal exploration: cap the log-std, falling linearly from "
                             f"the initial {base.policy.init_log_std:g} to --final-log-std "
                             "over this many updates, then held")
    levers.add_argument("--anchor-coef", type=float,
                        help="trust region around the best checkpoint on the selection "
                             "seeds: add this x KL(pi_best || pi) to the loss (needs "
                             "--select-episodes; default 0, off)")
    levers.add_argument("--rollback-margin", type=float,
                        help="when a checkpoint's selection episode success is more than "
                             "this below the best's, go on from the best checkpoint "
                             "(needs --select-episodes; default off)")
    levers.add_argument("--train-max-steps", type=int,
                        help="curriculum: cut training episodes after this many steps "
                             "(bootstrapped); selection and evaluation play full episodes")
    levers.add_argument("--warmup", action="store_true", default=None,
                        help="PPO: first play one episode length under the initial policy "
                             "and discard it, so training starts from every phase of the "
                             "episodes, not only their starts")
    levers.add_argument("--sync-clocks", action="store_true", default=None,
                        help="PPO: every environment's clock starts at 0 (lock-step "
                             "episodes and cuts) instead of staggered")
    levers.add_argument("--final-log-std", type=float,
                        help=f"the annealed log-std's end (default {base.ppo.final_log_std})")
    add_qp_rows_arguments(parser)
    parser.add_argument("--algo", choices=ALGOS,
                        help="ppo (default); apg: the team return differentiated through "
                             "env.step and the QP over --horizon steps (jcbf.train.apg), "
                             "--num-envs and --learning-rate then set APG's; es: evolution "
                             "strategies on the mean action's episodes (jcbf.train.es), "
                             "--learning-rate then sets its Adam's")
    parser.add_argument("--horizon", type=int,
                        help=f"APG window H in steps (default {base.apg.horizon})")
    parser.add_argument("--population", type=int,
                        help=f"ES: perturbations per update, even (default "
                             f"{base.es.population})")
    parser.add_argument("--es-episodes", type=int,
                        help=f"ES: episodes each perturbation plays (default "
                             f"{base.es.episodes})")
    parser.add_argument("--es-sigma", type=float,
                        help=f"ES: perturbation std in parameter units (default "
                             f"{base.es.sigma:g})")
    parser.add_argument("--es-distance", choices=ES_DISTANCES,
                        help="ES: the fitness' distance still to go, the straight line or "
                             f"around the obstacles (default {base.es.distance})")
    parser.add_argument("--es-geodesic-grid", type=int,
                        help=f"ES: nodes per side of the geodesic grid (default "
                             f"{base.es.geodesic_grid})")
    parser.add_argument("--init-from", metavar="RUN",
                        help="fine-tune: start from the network of this run folder's "
                             "checkpoint --init-step (same policy flags; fresh optimisers "
                             "and environments)")
    parser.add_argument("--init-step", metavar="best|last|N",
                        help="--init-from's checkpoint (default best: its best on the "
                             "selection seeds; the number is saved in config.json)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its latest checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--distributed", action="store_true",
                        help="multi-host: call jax.distributed.initialize() first (cluster "
                             "settings from the environment); see README, Training")
    return parser


_FLAG_FIELDS = {  # flag -> (dest, how to place it in a TrainConfig)
    "--num-envs": ("num_envs", "ppo"), "--num-steps": ("num_steps", "ppo"),
    "--learning-rate": ("learning_rate", "ppo"), "--updates": ("updates", None),
    "--seed": ("seed", None), "--checkpoint-every": ("checkpoint_every", None),
    "--eval-episodes": ("eval_episodes", None),
    "--select-episodes": ("select_episodes", None), "--epochs": ("epochs", "ppo"),
    "--minibatches": ("minibatches", "ppo"), "--objective": ("objective", "ppo"),
    "--gamma": ("gamma", "ppo"), "--ent-coef": ("ent_coef", "ppo"),
    "--critic-max-grad-norm": ("critic_max_grad_norm", "ppo"),
    "--critic-learning-rate": ("critic_learning_rate", "ppo"),
    "--target-kl": ("target_kl", "ppo"), "--lr-decay-updates": ("lr_decay_updates", "ppo"),
    "--noise-hold": ("noise_hold", "ppo"),
    "--std-decay-updates": ("std_decay_updates", "ppo"),
    "--train-max-steps": ("train_max_steps", None),
    "--anchor-coef": ("anchor_coef", "ppo"), "--rollback-margin": ("rollback_margin", "ppo"),
    "--final-log-std": ("final_log_std", "ppo"),
}
# Flags that set a ControllerConfig field of the same name.
_CONTROLLER_FLAGS = ("collision_penalty", "completion_bonus", "unfinished_cost",
                     "target_fade")
ON_OFF = {"on": True, "off": False}


def config_from_args(args: argparse.Namespace, base: TrainConfig) -> TrainConfig:
    """`base` with the flags that were given; a flag's value error names the flag."""
    top, ppo_kw = {}, {}
    for dest, where in _FLAG_FIELDS.values():
        value = getattr(args, dest)
        if value is None:
            continue
        (ppo_kw if where == "ppo" else top)[dest] = value
    # The canonical name of --scenario random (checks the random-layout flags), so that
    # the saved config rebuilds the same layout.
    scenario = scenario_name_from_args(args)
    if args.scenario is not None or args.scenario_file is not None:
        top.update(scenario=scenario, scenario_file=args.scenario_file)
    controller = base.controller
    if args.solver is not None:
        controller = dataclasses.replace(controller, solver=SolverConfig(name=args.solver))
    if args.neighbour_model is not None:
        controller = dataclasses.replace(controller, neighbour_model=args.neighbour_model)
    # --qp-rows etc. (given ones only: a resumed run keeps its saved rows).
    controller = dataclasses.replace(controller, **controller_overrides_from_args(
        args, base_capped=controller.qp_agent_rows is not None))
    if args.truncation is not None:
        ppo_kw["bootstrap_truncation"] = TRUNCATIONS[args.truncation]
    for name in _CONTROLLER_FLAGS:
        if getattr(args, name) is not None:
            value = check_number(name, getattr(args, name), 0.0)
            controller = dataclasses.replace(controller, **{name: value})
    for flag, field in (("value_clip", "clip_value"), ("value_norm", "value_norm")):
        if getattr(args, flag) is not None:
            ppo_kw[field] = ON_OFF[getattr(args, flag)]
    policy_config = base.policy
    if args.paper_features:
        policy_config = dataclasses.replace(policy_config, ego_features=False)
    if args.aggregation is not None:
        policy_config = dataclasses.replace(policy_config, aggregation=args.aggregation)
    if args.state_std:
        policy_config = dataclasses.replace(policy_config, state_dependent_std=True)
    if args.priorities:
        policy_config = dataclasses.replace(policy_config, priority_input=True)
        controller = dataclasses.replace(controller, draw_priorities=True)
    if args.warmup:
        ppo_kw["warmup"] = True
    if args.sync_clocks:
        ppo_kw["sync_clocks"] = True
    if args.perception is not None:
        ppo_kw["perception"] = parse_perception(args.perception)
    if args.policy_outputs is not None:
        names = tuple(name.strip() for name in args.policy_outputs.split(","))
        policy_config = dataclasses.replace(policy_config, outputs=names)
    if args.margin_max is not None:
        if "margin" not in policy_config.outputs:
            raise InputError("--margin-max bounds the learned margin; use it with "
                             "--policy-outputs gains,margin")
        policy_config = dataclasses.replace(policy_config, margin_max=args.margin_max)
    if args.target_max is not None:
        if "target" not in policy_config.outputs:
            raise InputError("--target-max bounds the learned CLF-target offset; use it "
                             "with --policy-outputs gains,target")
        policy_config = dataclasses.replace(policy_config, target_max=args.target_max)
    if args.share_priority_gain is not None:
        policy_config = dataclasses.replace(policy_config,
                                            share_priority_gain=args.share_priority_gain)
    if args.init_from is not None:
        top["init_from"] = args.init_from
    if args.init_step is not None:
        if args.init_from is None and base.init_from is None:
            raise InputError("--init-step names --init-from's checkpoint; use it with "
                             "--init-from RUN")
        step = parse_step(args.init_step, "--init-step")
        top["init_step"] = "last" if step is None else step
    # The configs validate their fields; cli_main names the flag of a field at fault.
    algo = base.algo if args.algo is None else args.algo
    apg_kw = {}
    if algo == "apg":  # the shared flags set the algorithm's own fields
        apg_kw = {k: ppo_kw.pop(k) for k in ("num_envs", "learning_rate", "gamma")
                  if k in ppo_kw}
    if args.horizon is not None:
        if algo != "apg":
            raise InputError("--horizon is APG's window; use it with --algo apg")
        apg_kw["horizon"] = args.horizon
    es_kw = {}
    if algo == "es" and "learning_rate" in ppo_kw:
        es_kw["learning_rate"] = ppo_kw.pop("learning_rate")
    for flag, field in (("population", "population"), ("es_episodes", "episodes"),
                        ("es_sigma", "sigma"), ("es_distance", "distance"),
                        ("es_geodesic_grid", "geodesic_grid")):
        if getattr(args, flag) is not None:
            if algo != "es":
                raise InputError(f"--{flag.replace('_', '-')} is an ES setting; use it "
                                 "with --algo es")
            es_kw[field] = getattr(args, flag)
    ppo_config = dataclasses.replace(base.ppo, **ppo_kw)
    apg_config = dataclasses.replace(base.apg, **apg_kw)
    es_config = dataclasses.replace(base.es, **es_kw)
    return dataclasses.replace(base, ppo=ppo_config, apg=apg_config, es=es_config,
                               policy=policy_config, controller=controller, algo=algo,
                               **top)


def _check_resume_flags(args: argparse.Namespace, saved: TrainConfig) -> TrainConfig:
    """On resume only --updates may change; any other differing flag is an error."""
    wanted = config_from_args(args, saved)
    allowed = dataclasses.replace(saved, updates=wanted.updates)
    if wanted != allowed:
        diff = [k for k in config_differences(saved, wanted) if k != "updates"]
        raise InputError(f"--resume uses the run's saved config; these flags differ from it: "
                         f"{', '.join(diff)} (start a new --out to change them)")
    return wanted


@cli_main(flags=FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.distributed:
        jax.distributed.initialize()
    run_dir = Path(args.out)
    if args.resume:
        if not (run_dir / run_folder.CONFIG_FILE).exists():
            raise InputError(f"--resume: nothing to resume in '{run_dir}' "
                             f"(no {run_folder.CONFIG_FILE})")
        config = _check_resume_flags(args, run_folder.read_run_config(run_dir))
        check_devices(config)
        scenario = run_folder.run_scenario(run_dir)
        if not run_folder.has_checkpoints(run_dir):
            raise InputError(f"--resume: '{run_dir}' has no checkpoint yet")
    else:
        config = config_from_args(args, TrainConfig())
        scenario = get_scenario(config.scenario if config.scenario_file is None else None,
                                config.scenario_file)
        # The policy's neighbour limit is the one cap when it is set (never both).
        if config.policy.max_agent_neighbours is None:
            config = dataclasses.replace(
                config, controller=default_cap(config.controller, scenario, args))
        check_devices(config)
        if config.init_from is not None:
            config = resolve_init_step(config)  # "best" -> its number, in config.json
            print(f"network from '{config.init_from}', checkpoint {config.init_step}",
                  file=sys.stderr)
        check_writable(run_dir / run_folder.CONFIG_FILE, "run folder")
        if run_folder.has_checkpoints(run_dir):  # refuse before overwriting that run's config
            raise InputError(f"'{run_dir}' already holds checkpoints; pass --resume to "
                             "continue that run or choose a new --out")
    run_folder.write_run_files(run_dir, config, None if args.resume else scenario)

    t0 = time.perf_counter()
    _, rows = train(config, scenario, run_dir, resume=args.resume,
                    progress=not args.no_progress)
    last = rows[-1] if rows else {}
    summary = {"run": str(run_dir), "updates": config.updates,
               "wall_s": round(time.perf_counter() - t0, 1),
               "env_steps": last.get("env_steps"),
               "last_episode_success": last.get("episode_success"),
               "last_episode_return": last.get("episode_return")}
    eval_path = run_dir / run_folder.EVAL_DIR / "eval.json"
    if eval_path.exists():
        summary["eval"] = headline_means(json.loads(eval_path.read_text())["metrics"])
    print(json.dumps(summary, sort_keys=True))
    return 0
