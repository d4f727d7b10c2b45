"""Do the two solvers produce the same controls along a rollout?

    python experiments/rollout_agreement.py [--solver-a exact] [--solver-b osqp] [--seed 0]

For every named scenario, runs the fixed-CBF (1, 1) episode with solver A, rebuilds every
agent's QP at every step from the rollout alone (positions, previous controls, goals,
obstacles) and solves it with solver B. Reports, per scenario, the steps where B solved,
where B's verdict differs, and max |u_A - u_B| where both solved. Whole-episode metrics
cannot match exactly once one solver fails a step (the agent then stands still and the
episodes part ways), so this compares the solvers on the same states.
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import policies, rollout
from jcbf.config import ControllerConfig, SolverConfig
from jcbf.model import controller, env, qp
from jcbf.scenarios import NAMED_SCENARIOS, get_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solver-a", default="exact")
    parser.add_argument("--solver-b", default="osqp")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    theta = jnp.asarray([1.0, 1.0, 1.0, 1.0], jnp.float32)
    results = {}
    for name in NAMED_SCENARIOS:
        scenario = get_scenario(name)
        params_a = env.make_env_params(
            scenario, ControllerConfig(solver=SolverConfig(name=args.solver_a)))
        traj = rollout.compiled_rollout(jax.random.PRNGKey(args.seed), params_a,
                                        policies.FixedCBF(theta), scenario.max_steps)
        t_real = int(traj.length)
        solver_b = SolverConfig(name=args.solver_b)
        # The layout the episode really used (reset draws its own perturbation key).
        state0 = env.reset(jax.random.PRNGKey(args.seed), params_a).replace(
            goals=traj.goals, starts=traj.starts, obstacles=traj.obstacles)

        @jax.jit
        def resolve(positions, velocities, reached, params=params_a, state0=state0,
                    solver_b=solver_b):
            state = state0.replace(positions=positions, velocities=velocities,
                                   reached=reached)
            probs = controller.agent_problems(
                state, jnp.broadcast_to(theta, (positions.shape[0], 4)), params)
            return jax.vmap(lambda p: qp.solve(p, solver_b))(probs)

        pos = traj.positions[:t_real]
        vel = jnp.concatenate([jnp.zeros_like(pos[:1]), traj.controls[: t_real - 1]])
        sol = jax.vmap(resolve)(pos, vel, traj.reached[:t_real])
        active = ~np.asarray(traj.reached[:t_real]) & np.asarray(params_a.agent_mask)
        status_a = np.asarray(traj.status[:t_real])
        status_b = np.asarray(sol.status)
        both = active & (status_a == qp.SOLVED) & (status_b == qp.SOLVED)
        du = np.abs(np.asarray(sol.u) - np.asarray(traj.controls[:t_real]))
        results[name] = {
            "agent_steps": int(active.sum()),
            "b_solved": int((active & (status_b == qp.SOLVED)).sum()),
            "b_unconverged": int((active & (status_b == qp.UNCONVERGED)).sum()),
            "verdict_differs": int((active & ((status_a == qp.INFEASIBLE)
                                              != (status_b == qp.INFEASIBLE))
                                    & (status_b != qp.UNCONVERGED)).sum()),
            "max_abs_du_both_solved": float(du[both].max()) if both.any() else 0.0,
        }
        print(name, results[name], flush=True)
    print(json.dumps({"a": args.solver_a, "b": args.solver_b, "seed": args.seed,
                      "results": results}))


if __name__ == "__main__":
    main()
