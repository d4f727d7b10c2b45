"""``python -m jcbf.rollout``: one fixed- or random-CBF episode.

::

    python -m jcbf.rollout (--scenario NAME | --scenario-file F) [--policy fixed|random] \
        [--zeta Z --eta E [--zeta-a .. --zeta-o .. --eta-a .. --eta-o ..]] [--seed S] \
        [--solver exact|osqp] [--max-steps N] --out r.npz \
        [--qp-rows KA,KO [--neighbour-backend dense|cells] [--cell-capacity C]]

writes the rollout file and prints the DESIGN-2 metrics as one JSON line, last on stdout.
``--policy fixed`` (the default) needs ``--zeta`` and ``--eta``; ``--policy random``
(:class:`jcbf.policies.RandomCBF`, policy key :func:`jcbf.rollout.random_policy_keys` of
the seed) refuses them.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from jcbf.cli.common import (
    Parser,
    add_qp_rows_arguments,
    add_scenario_arguments,
    cli_main,
    controller_overrides_from_args,
    default_cap,
    scenario_from_args,
)
from jcbf.common.errors import InputError
from jcbf.common.files import check_writable
from jcbf.common.validate import check_int, check_seed
from jcbf.config import SOLVERS, ControllerConfig, SolverConfig
from jcbf.model import env
from jcbf.policies import FixedCBF, RandomCBF, fixed_cbf_params
from jcbf.rollout import records
from jcbf.rollout.scan import compiled_rollout, random_policy_keys, to_record, trajectory_metrics

POLICIES = ("fixed", "random")
_CBF_FLAGS = ("zeta", "eta", "zeta_a", "zeta_o", "eta_a", "eta_o")


def _policy_from_args(args: argparse.Namespace):
    """(policy, cbf_params [4] or None) for --policy and the CBF flags, validated."""
    if args.policy == "random":
        given = [f"--{name.replace('_', '-')}" for name in _CBF_FLAGS
                 if getattr(args, name) is not None]
        if given:
            raise InputError(f"{', '.join(given)} cannot be used with --policy random "
                             "(it draws its own parameters)")
        return RandomCBF(random_policy_keys([args.seed])[0]), None
    for name in ("zeta", "eta"):
        if getattr(args, name) is None:
            raise InputError(f"--{name} is required with --policy fixed")
    theta = fixed_cbf_params(args.zeta, args.eta, args.zeta_a, args.zeta_o, args.eta_a,
                             args.eta_o)
    return FixedCBF(jnp.asarray(theta)), theta


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="python -m jcbf.rollout",
        description="Run one fixed- or random-CBF episode, write its rollout file, print its "
                    "metrics.",
    )
    add_scenario_arguments(parser)
    parser.add_argument("--policy", choices=POLICIES, default="fixed",
                        help="fixed (default): constant --zeta/--eta; random: RandomCBF, "
                             "parameters redrawn every 10 steps (refuses --zeta/--eta)")
    parser.add_argument("--zeta", type=float, default=None,
                        help="zeta_a = zeta_o (> 0); required with --policy fixed")
    parser.add_argument("--eta", type=float, default=None,
                        help="eta_a = eta_o (>= 1); required with --policy fixed")
    for name in ("zeta-a", "zeta-o", "eta-a", "eta-o"):
        parser.add_argument(f"--{name}", type=float, default=None,
                            help=f"override {name.replace('-', '_')} (--policy fixed)")
    parser.add_argument("--seed", type=int, default=0, help="perturbation seed (>= 0)")
    parser.add_argument("--solver", choices=SOLVERS, default="exact",
                        help="QP solver: exact (default) or osqp (jaxopt BoxOSQP reference)")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="episode cap (default: the scenario's)")
    add_qp_rows_arguments(parser)
    parser.add_argument("--out", required=True, help="rollout file to write (.npz)")
    return parser


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_seed("seed", args.seed)
    policy, theta = _policy_from_args(args)
    if args.max_steps is not None:
        check_int("max_steps", args.max_steps, 1)
    if not args.out.endswith(".npz"):
        raise InputError(f"--out must end in .npz, got '{args.out}'")
    controller = controller_overrides_from_args(args)
    check_writable(args.out, "rollout file")
    scenario = scenario_from_args(args)
    config = default_cap(ControllerConfig(solver=SolverConfig(name=args.solver), **controller),
                         scenario, args)
    params = env.make_env_params(scenario, config, max_steps=args.max_steps)
    num_steps = int(params.max_steps)

    start = time.perf_counter()
    traj = compiled_rollout(jax.random.PRNGKey(args.seed), params, policy, num_steps)
    traj = jax.block_until_ready(traj)
    seconds = time.perf_counter() - start
    record = to_record(traj, params)
    records.save_rollout(args.out, record)
    result = {k: float(v) for k, v in jax.device_get(trajectory_metrics(traj, params)).items()}
    result.update(scenario=scenario.name, seed=args.seed, solver=args.solver,
                  policy=args.policy, steps=int(traj.length), wall_s=round(seconds, 3),
                  out=args.out)
    if params.tables is not None:  # what the cap approximated, per real agent-step
        steps = max(int(traj.length), 1) * scenario.num_agents
        result.update(qp_rows=[params.tables.agent_rows, params.tables.obstacle_rows],
                      truncated_rate=float(np.sum(traj.truncated)) / steps,
                      uncertified_rate=float(np.sum(traj.uncertified)) / steps)
    if theta is not None:
        result["cbf_params"] = [float(v) for v in theta]
    else:
        result["period"] = policy.period
    print(json.dumps(result, sort_keys=True))
    return 0

