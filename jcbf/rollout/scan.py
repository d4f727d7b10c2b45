"""One episode as one ``lax.scan``: reset, then a policy and ``env.step`` per step.

A *policy* maps ``(key, state) -> cbf_params [N, 4]`` (:mod:`jcbf.policies`). Evaluation
episodes freeze once done (no auto-reset), so a trajectory of static length
``num_steps`` holds one episode whose real length is ``Trajectory.length``;
:func:`to_record` trims it into the DESIGN-4 record. Batches of episodes are
:mod:`jcbf.rollout.runner`'s job.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jcbf.model import env, qp
from jcbf.model import perception as perception_model
from jcbf.model.controller import faded_offsets
from jcbf.rollout import causes, metrics
from jcbf.rollout.step import policy_step

# A policy is a pytree callable (key, state[, sensed][, tables=]) -> cbf_params [N, 4], or
# a graph policy (jcbf.rollout.step).
Policy = Callable[[jax.Array, env.EnvState], jax.Array]
# fold_in(episode key, SENSING_STREAM): the perception model's noise and drops (1 is the
# random CBF's, random_policy_keys).
SENSING_STREAM = 2


@struct.dataclass
class Trajectory:
    """One episode of static length T (frozen after done).

    positions [T+1, N, 2]; controls [T, N, 2]; cbf_params [T, N, 4]; status [T, N] int32;
    reached [T+1, N]; rewards [T, N]; goals, starts [N, 2]; obstacles [M, 2];
    length [] int32: the real number of steps taken (<= T); outputs: the policy's
    declared outputs beyond the gains (:class:`jcbf.model.cbf_params.OutputField`),
    rollout-file key -> [T, N, ...] (empty for the paper's policy); truncated,
    uncertified [T, N] bool: a capped QP's table was full, its solve violated a row the
    cap dropped (:class:`jcbf.model.controller.Controls`; False without a cap).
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
    outputs: dict = struct.field(default_factory=dict)
    truncated: jax.Array | None = None
    uncertified: jax.Array | None = None

    @property
    def feasible(self) -> jax.Array:
        return self.status == qp.SOLVED


def rollout(key: jax.Array, params: env.EnvParams, policy: Policy, num_steps: int,
            perception: perception_model.PerceptionParams | None = None) -> Trajectory:
    """Reset with `key`, then run `policy` for at most `num_steps` steps (static int).

    perception: what the agents sense (a :class:`jcbf.model.perception.PerceptionParams`
    level); the policy and every QP read that view, the dynamics the true state. Its noise and drops
    draw from ``fold_in(key, SENSING_STREAM)``, a stream of their own, so the layout and
    the policy's samples are those of the same seed without perception. None: perfect
    sensing on the true state (no view is built).
    """
    sense_stream = None if perception is None else jax.random.fold_in(key, SENSING_STREAM)
    key_reset, key_policy = jax.random.split(key)
    del key
    state0 = env.reset(key_reset, params)
    history0 = (None if perception is None else
                perception_model.init_history(state0.positions, state0.velocities,
                                              perception.history - 1))

    def body(carry, keys):
        state, history = carry
        step_key, sense_key = keys
        sensed = (None if perception is None else
                  perception_model.perceive(sense_key, history, state.obstacles, perception))
        result = policy_step(step_key, state, params, policy, sensed)
        next_state, reward, info = result.state, result.reward, result.info
        theta, extras = result.cbf_params.to_array(), result.cbf_params.extras
        # Finished episodes stand still: the scan has a static length.
        frozen = state.done
        next_state = jax.tree.map(lambda old, new: jnp.where(frozen, old, new), state,
                                  next_state)
        if history is not None:
            history = perception_model.push_history(history, next_state.positions,
                                                    next_state.velocities)
        status = jnp.where(frozen, qp.SOLVED, info["status"])
        controls = jnp.where(frozen, 0.0, info["controls"])
        reward = jnp.where(frozen, 0.0, reward)
        flags = (info["truncated"] & ~frozen, info["uncertified"] & ~frozen)
        out = (next_state.positions, next_state.reached, controls, theta, status, reward,
               ~frozen, extras, flags)
        return (next_state, history), out

    keys = (jax.random.split(key_policy, num_steps),
            None if sense_stream is None else jax.random.split(sense_stream, num_steps))
    _, (pos, reached, controls, theta, status, rewards, took, extras, flags) = jax.lax.scan(
        body, (state0, history0), keys)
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
        outputs=extras,
        truncated=flags[0],
        uncertified=flags[1],
    )


# Jitted: run op by op (the rollout CLI, tests) its few hundred small ops cost ~7 s of
# per-op compiles on a 2-core CPU against ~1 s for the one program; inside a jit or vmap
# it is inlined as before.
@jax.jit
def trajectory_metrics(traj: Trajectory, params: env.EnvParams) -> dict[str, jax.Array]:
    """DESIGN-2 metrics of one (untrimmed) trajectory, with ``unconverged_rate``,
    ``return`` and the failure-cause counts ``cause_<name>`` (:mod:`jcbf.rollout.causes`);
    vmap for batches."""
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
    # How many agents ended for each reason (jcbf.rollout.causes).
    m.update(causes.cause_counts(causes.failure_causes(
        traj.positions, traj.feasible, traj.reached, traj.obstacles, params.agent_radii,
        params.obstacle_radii, params.sigma, params.agent_mask, params.obstacle_mask,
        traj.length)))
    return m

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


def to_record(traj: Trajectory, params: env.EnvParams) -> dict[str, np.ndarray]:
    """Trim one trajectory to its real length and padding, as the DESIGN-4 record."""
    t = int(traj.length)
    n = int(np.sum(np.asarray(params.agent_mask)))
    m = int(np.sum(np.asarray(params.obstacle_mask)))
    a = lambda x: np.asarray(x)
    scalar = lambda x: np.asarray(x, np.float64)
    record = {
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
        # DESIGN 4's optional keys of the outputs a policy declares beyond the gains.
        **{key: a(value)[:t, :n] for key, value in traj.outputs.items()
           if key != "clf_offsets"},
    }
    if "clf_offsets" in traj.outputs:  # DESIGN 4 records the point the CLF row used
        goals = a(traj.goals)[None, :n]
        record["clf_targets"] = goals + a(faded_offsets(
            traj.outputs["clf_offsets"][:t, :n], traj.positions[:t, :n] - goals,
            params.target_fade))
    return record


compiled_rollout = jax.jit(rollout, static_argnames="num_steps")
