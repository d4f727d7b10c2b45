"""Episodes: one jitted ``lax.scan`` per rollout, batches as a ``vmap``, rollout files.

A *policy* here maps ``(key, state) -> cbf_params [N, 4]``; :class:`FixedCBF` gives
constant parameters (the fixed-CBF baseline). Evaluation episodes freeze once done (no
auto-reset), so a trajectory of static length ``num_steps`` holds one episode whose real
length is ``Trajectory.length``; :func:`to_record` trims it into the DESIGN-4 record.

CLI::

    python -m jcbf.rollout (--scenario NAME | --scenario-file F) --zeta Z --eta E \
        [--zeta-a .. --zeta-o .. --eta-a .. --eta-o ..] [--seed S] [--solver exact|osqp] \
        --out r.npz

writes the rollout file and prints the DESIGN-2 metrics as one JSON line, last on stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jcbf import env, metrics, qp, records
from jcbf.config import SOLVERS, ControllerConfig, SolverConfig
from jcbf.errors import InputError, cli_main
from jcbf.files import check_writable
from jcbf.scenarios import add_scenario_arguments, scenario_from_args

# A policy is a pytree callable (key, state) -> cbf_params [N, 4].
Policy = Callable[[jax.Array, env.EnvState], jax.Array]


@struct.dataclass
class Trajectory:
    """One episode of static length T (frozen after done).

    positions [T+1, N, 2]; controls [T, N, 2]; cbf_params [T, N, 4]; status [T, N] int32;
    reached [T+1, N]; rewards [T, N]; goals, starts [N, 2]; obstacles [M, 2];
    length [] int32: the real number of steps taken (<= T).
    """

    positions: jax.Array
    controls: jax.Array
    cbf_params: jax.Array
    status: jax.Array
    reached: jax.Array
    rewards: jax.Array
    goals: jax.Array
    starts: jax.Array
    obstacles: jax.Array
    length: jax.Array

    @property
    def feasible(self) -> jax.Array:
        return self.status == qp.SOLVED


@struct.dataclass
class FixedCBF:
    """The fixed-CBF policy: constant (zeta_a, zeta_o, eta_a, eta_o) [4] for every agent
    and step. A pytree, so a jitted rollout compiles once for all parameter values."""

    cbf_params: jax.Array

    def __call__(self, key, state):
        del key
        return jnp.broadcast_to(self.cbf_params, (state.positions.shape[0], 4))


def rollout(key: jax.Array, params: env.EnvParams, policy: Policy, num_steps: int
            ) -> Trajectory:
    """Reset with `key`, then run `policy` for at most `num_steps` steps (static int)."""
    key_reset, key_policy = jax.random.split(key)
    del key
    state0 = env.reset(key_reset, params)

    def body(state, step_key):
        theta = policy(step_key, state)
        next_state, reward, _, info = env.step(state, theta, params)
        # Finished episodes stand still: the scan has a static length.
        frozen = state.done
        next_state = jax.tree.map(lambda old, new: jnp.where(frozen, old, new), state,
                                  next_state)
        status = jnp.where(frozen, qp.SOLVED, info["status"])
        controls = jnp.where(frozen, 0.0, info["controls"])
        reward = jnp.where(frozen, 0.0, reward)
        out = (next_state.positions, next_state.reached, controls, theta, status, reward,
               ~frozen)
        return next_state, out

    keys = jax.random.split(key_policy, num_steps)
    _, (pos, reached, controls, theta, status, rewards, took) = jax.lax.scan(body, state0, keys)
    return Trajectory(
        positions=jnp.concatenate([state0.positions[None], pos]),
        controls=controls,
        cbf_params=theta,
        status=status.astype(jnp.int32),
        reached=jnp.concatenate([state0.reached[None], reached]),
        rewards=rewards,
        goals=state0.goals,
        starts=state0.starts,
        obstacles=state0.obstacles,
        length=jnp.sum(took).astype(jnp.int32),
    )


def trajectory_metrics(traj: Trajectory, params: env.EnvParams) -> dict[str, jax.Array]:
    """DESIGN-2 metrics of one (untrimmed) trajectory; vmap for batches."""
    m = metrics.episode_metrics(
        traj.positions, traj.controls, traj.feasible, traj.reached, traj.goals,
        traj.obstacles, params.agent_radii, params.obstacle_radii, params.u_max,
        agent_mask=params.agent_mask, obstacle_mask=params.obstacle_mask,
        num_steps=traj.length, max_steps=params.max_steps,
    )
    valid = (jnp.arange(traj.status.shape[0]) < traj.length)[:, None] & params.agent_mask
    m["unconverged_rate"] = jnp.sum(valid & (traj.status == qp.UNCONVERGED)) / jnp.maximum(
        jnp.sum(valid), 1)
    m["return"] = jnp.sum(traj.rewards)
    return m


def fixed_cbf_rollouts(keys: jax.Array, params: env.EnvParams, cbf_params: jax.Array,
                       num_steps: int):
    """Many fixed-CBF episodes in one call: seeds [S] x parameter sets [P, 4].

    Returns (Trajectory with leading axes [P, S], metrics dict of [P, S] arrays).
    Jit this function with num_steps static (see :func:`compiled_fixed_cbf_rollouts`).
    """

    def one(theta, key):
        traj = rollout(key, params, FixedCBF(theta), num_steps)
        return traj, trajectory_metrics(traj, params)

    over_seeds = jax.vmap(one, in_axes=(None, 0))
    return jax.vmap(over_seeds, in_axes=(0, None))(cbf_params, keys)


def episode_keys(seeds) -> jax.Array:
    """Reset keys [S, 2] for integer seeds: episode `seed` always starts from
    ``jax.random.PRNGKey(seed)``, so every tool (rollout, sweep, evaluate) that is given
    the same seeds plays the same perturbed layouts."""
    return jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])


compiled_fixed_cbf_rollouts = jax.jit(fixed_cbf_rollouts, static_argnames="num_steps")
compiled_rollout = jax.jit(rollout, static_argnames="num_steps")


def to_record(traj: Trajectory, params: env.EnvParams) -> dict[str, np.ndarray]:
    """Trim one trajectory to its real length and padding, as the DESIGN-4 record."""
    t = int(traj.length)
    n = int(np.sum(np.asarray(params.agent_mask)))
    m = int(np.sum(np.asarray(params.obstacle_mask)))
    a = lambda x: np.asarray(x)
    scalar = lambda x: np.asarray(x, np.float64)
    return {
        "positions": a(traj.positions)[: t + 1, :n].astype(np.float64),
        "controls": a(traj.controls)[:t, :n].astype(np.float64),
        "cbf_params": a(traj.cbf_params)[:t, :n].astype(np.float64),
        "feasible": a(traj.feasible)[:t, :n].astype(bool),
        "reached": a(traj.reached)[: t + 1, :n].astype(bool),
        "goals": a(traj.goals)[:n].astype(np.float64),
        "obstacles": a(traj.obstacles)[:m].astype(np.float64),
        "agent_radii": a(params.agent_radii)[:n].astype(np.float64),
        "obstacle_radii": a(params.obstacle_radii)[:m].astype(np.float64),
        "dt": scalar(params.dt),
        "u_max": scalar(params.u_max),
        "sigma": scalar(params.sigma),
        "xi": scalar(params.xi),
        "eps": scalar(params.eps),
        "goal_tol": scalar(params.goal_tol),
    }


def _positive_finite(flag: str, value: float, minimum: float, inclusive: bool) -> float:
    ok = math.isfinite(value) and (value >= minimum if inclusive else value > minimum)
    if not ok:
        bound = f">= {minimum}" if inclusive else f"> {minimum}"
        raise InputError(f"{flag} must be a finite number {bound}, got {value}")
    return value


def parse_cbf_params(zeta: float, eta: float, zeta_a=None, zeta_o=None, eta_a=None,
                     eta_o=None) -> np.ndarray:
    """(zeta_a, zeta_o, eta_a, eta_o) from the CLI flags, validated: zeta > 0, eta >= 1."""
    _positive_finite("--zeta", zeta, 0.0, inclusive=False)
    _positive_finite("--eta", eta, 1.0, inclusive=True)
    out = []
    for flag, value, default, minimum, inclusive in (
        ("--zeta-a", zeta_a, zeta, 0.0, False),
        ("--zeta-o", zeta_o, zeta, 0.0, False),
        ("--eta-a", eta_a, eta, 1.0, True),
        ("--eta-o", eta_o, eta, 1.0, True),
    ):
        value = default if value is None else _positive_finite(flag, value, minimum, inclusive)
        out.append(value)
    return np.asarray(out, np.float32)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m jcbf.rollout",
        description="Run one fixed-CBF episode, write its rollout file, print its metrics.",
    )
    add_scenario_arguments(parser)
    parser.add_argument("--zeta", type=float, required=True, help="zeta_a = zeta_o (> 0)")
    parser.add_argument("--eta", type=float, required=True, help="eta_a = eta_o (>= 1)")
    for name in ("zeta-a", "zeta-o", "eta-a", "eta-o"):
        parser.add_argument(f"--{name}", type=float, default=None,
                            help=f"override {name.replace('-', '_')}")
    parser.add_argument("--seed", type=int, default=0, help="perturbation seed (>= 0)")
    parser.add_argument("--solver", choices=SOLVERS, default="exact",
                        help="QP solver: exact (default) or osqp (jaxopt BoxOSQP reference)")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="episode cap (default: the scenario's)")
    parser.add_argument("--out", required=True, help="rollout file to write (.npz)")
    return parser


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    theta = parse_cbf_params(args.zeta, args.eta, args.zeta_a, args.zeta_o, args.eta_a,
                             args.eta_o)
    if not 0 <= args.seed < 2**32:  # PRNGKey folds larger seeds onto smaller ones
        raise InputError(f"--seed must be in [0, 2**32), got {args.seed}")
    if args.max_steps is not None and args.max_steps < 1:
        raise InputError(f"--max-steps must be >= 1, got {args.max_steps}")
    if not args.out.endswith(".npz"):
        raise InputError(f"--out must end in .npz, got '{args.out}'")
    check_writable(args.out, "rollout file")
    scenario = scenario_from_args(args)
    config = ControllerConfig(solver=SolverConfig(name=args.solver))
    params = env.make_env_params(scenario, config, max_steps=args.max_steps)
    num_steps = int(params.max_steps)

    start = time.perf_counter()
    traj = compiled_rollout(jax.random.PRNGKey(args.seed), params,
                            FixedCBF(jnp.asarray(theta)), num_steps)
    traj = jax.block_until_ready(traj)
    seconds = time.perf_counter() - start
    record = to_record(traj, params)
    records.save_rollout(args.out, record)
    result = {k: float(v) for k, v in jax.device_get(trajectory_metrics(traj, params)).items()}
    result.update(scenario=scenario.name, seed=args.seed, solver=args.solver,
                  cbf_params=[float(v) for v in theta], steps=int(traj.length),
                  wall_s=round(seconds, 3), out=args.out)
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
