"""Episodes: one jitted ``lax.scan`` per rollout, batches as a ``vmap``, rollout files.

A *policy* here maps ``(key, state) -> cbf_params [N, 4]``; :class:`FixedCBF` gives
constant parameters (the fixed-CBF baseline), :class:`RandomCBF` random parameters redrawn
every 10 steps (the paper's random-CBF baseline). Evaluation episodes freeze once done (no
auto-reset), so a trajectory of static length ``num_steps`` holds one episode whose real
length is ``Trajectory.length``; :func:`to_record` trims it into the DESIGN-4 record.

CLI::

    python -m jcbf.rollout (--scenario NAME | --scenario-file F) [--policy fixed|random] \
        [--zeta Z --eta E [--zeta-a .. --zeta-o .. --eta-a .. --eta-o ..]] [--seed S] \
        [--solver exact|osqp] [--max-steps N] --out r.npz

writes the rollout file and prints the DESIGN-2 metrics as one JSON line, last on stdout.
``--policy fixed`` (the default) needs ``--zeta`` and ``--eta``; ``--policy random``
(:class:`RandomCBF`, policy key :func:`random_policy_keys` of the seed) refuses them.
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

from jcbf.cli.common import cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import check_writable
from jcbf.config import ETA_RANGE, SOLVERS, ZETA_RANGE, ControllerConfig, SolverConfig
from jcbf.model import env, qp
from jcbf.rollout import metrics, records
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


# Lower and upper bounds of (zeta_a, zeta_o, eta_a, eta_o) for RandomCBF (DESIGN 1).
RANDOM_CBF_LOW = (ZETA_RANGE[0], ZETA_RANGE[0], ETA_RANGE[0], ETA_RANGE[0])
RANDOM_CBF_HIGH = (ZETA_RANGE[1], ZETA_RANGE[1], ETA_RANGE[1], ETA_RANGE[1])
RANDOM_CBF_PERIOD = 10  # steps between redraws (the paper's "every 10 time steps")


@struct.dataclass
class RandomCBF:
    """The random-CBF baseline: parameters redrawn every `period` steps (paper, Fig. 5).

    At step t every agent i gets its own (zeta_a, zeta_o, eta_a, eta_o), each component
    drawn independently and uniformly on its *linear* range, zeta in [0.1, 10) and eta in
    [1, 2) (the paper says "uniformly within their ranges"; a linear, not log, uniform
    puts about 90% of the zeta draws above 1), from
    ``jax.random.fold_in(self.key, state.t // period)``. The draw therefore depends only on
    the episode's key and the period index: parameters are constant for `period` steps and
    the same for a given key, whatever happens in the episode. The per-step key passed by
    :func:`rollout` is ignored.

    Fields: key, a PRNG key array [2] (one per episode, see :func:`random_policy_keys`);
    period (static int >= 1).
    """

    key: jax.Array
    period: int = struct.field(pytree_node=False, default=RANDOM_CBF_PERIOD)

    def __call__(self, key, state):
        del key
        n = state.positions.shape[0]
        draw_key = jax.random.fold_in(self.key, state.t // self.period)
        low = jnp.asarray(RANDOM_CBF_LOW, jnp.float32)
        high = jnp.asarray(RANDOM_CBF_HIGH, jnp.float32)
        return jax.random.uniform(draw_key, (n, 4), jnp.float32, minval=low, maxval=high)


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


def random_policy_keys(seeds) -> jax.Array:
    """RandomCBF keys [S, 2] for integer seeds: ``fold_in(PRNGKey(seed), 1)``.

    Different from the episode key ``PRNGKey(seed)`` of :func:`episode_keys` and from the
    reset key that :func:`rollout` splits off it (``split(PRNGKey(seed))[0]``, which is
    ``fold_in(PRNGKey(seed), 0)``), so the random parameters are independent of the
    layout's perturbation. Note: with JAX's default partitionable threefry it *equals*
    rollout's other half, ``split(PRNGKey(seed))[1]``, the parent of the per-step keys
    (so RandomCBF's period-j draw uses step j's key); this is harmless because RandomCBF
    ignores the per-step keys, but a policy that samples from them and also takes this
    key would see correlated draws.
    """
    return jax.vmap(lambda k: jax.random.fold_in(k, 1))(episode_keys(seeds))


def _check_period(period) -> int:
    if isinstance(period, bool) or not isinstance(period, int | np.integer) or period < 1:
        raise ValueError(f"period must be an int >= 1, got {period!r}")
    return int(period)


def random_cbf_rollouts(keys: jax.Array, policy_keys: jax.Array, params: env.EnvParams,
                        num_steps: int, period: int = RANDOM_CBF_PERIOD):
    """Random-CBF episodes in one call: episode keys [S, 2] with policy keys [S, 2].

    Episode s is ``rollout(keys[s], params, RandomCBF(policy_keys[s], period), num_steps)``.
    Returns (Trajectory with leading axis [S], metrics dict of [S] arrays).
    Jit with num_steps and period static (see :func:`compiled_random_cbf_rollouts`).
    """
    period = _check_period(period)

    def one(key, policy_key):
        traj = rollout(key, params, RandomCBF(policy_key, period), num_steps)
        return traj, trajectory_metrics(traj, params)

    return jax.vmap(one)(keys, policy_keys)


compiled_fixed_cbf_rollouts = jax.jit(fixed_cbf_rollouts, static_argnames="num_steps")
compiled_random_cbf_rollouts = jax.jit(random_cbf_rollouts,
                                       static_argnames=("num_steps", "period"))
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
    theta = parse_cbf_params(args.zeta, args.eta, args.zeta_a, args.zeta_o, args.eta_a,
                             args.eta_o)
    return FixedCBF(jnp.asarray(theta)), theta


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
    parser.add_argument("--out", required=True, help="rollout file to write (.npz)")
    return parser


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not 0 <= args.seed < 2**32:  # PRNGKey folds larger seeds onto smaller ones
        raise InputError(f"--seed must be in [0, 2**32), got {args.seed}")
    policy, theta = _policy_from_args(args)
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
    traj = compiled_rollout(jax.random.PRNGKey(args.seed), params, policy, num_steps)
    traj = jax.block_until_ready(traj)
    seconds = time.perf_counter() - start
    record = to_record(traj, params)
    records.save_rollout(args.out, record)
    result = {k: float(v) for k, v in jax.device_get(trajectory_metrics(traj, params)).items()}
    result.update(scenario=scenario.name, seed=args.seed, solver=args.solver,
                  policy=args.policy, steps=int(traj.length), wall_s=round(seconds, 3),
                  out=args.out)
    if theta is not None:
        result["cbf_params"] = [float(v) for v in theta]
    else:
        result["period"] = policy.period
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
