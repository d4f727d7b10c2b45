"""The one batched runner: many episodes in one compiled call, for every kind of policy.

:func:`episodes` is the only place where episodes are batched. Sweep, evaluate, the
paper's experiments and the benchmarks all call it, through the thin front-ends below,
so that a given seed plays the same layout everywhere (:func:`episode_keys`) and a
fixed, random or online CBF is scored by the same code (:func:`trajectory_metrics`).

How the policy is batched is ``policy_axis`` (static):

* ``None``: one policy for every seed (the trained online CBF) -> leading axis [S];
* ``"seed"``: the policy's array leaves have a leading [S] axis, one policy per seed
  (RandomCBF's per-episode keys) -> [S];
* ``"grid"``: the leaves have a leading [P] axis and every policy plays every seed (a
  grid of fixed CBFs) -> [P, S].

Each returns ``(Trajectory, metrics)``: a :class:`~jcbf.rollout.scan.Trajectory` and a
dict of metric arrays with those leading axes (episodes are ``num_steps`` long, frozen
after done; :func:`~jcbf.rollout.scan.to_record` trims one).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax

from jcbf.config import PolicyConfig
from jcbf.model import env
from jcbf.model import perception as perception_model
from jcbf.policies import RANDOM_CBF_PERIOD, FixedCBF, OnlineCBF, RandomCBF, check_period
from jcbf.rollout.scan import (
    Policy,
    episode_keys,
    random_policy_keys,
    rollout,
    trajectory_metrics,
)

POLICY_AXES = (None, "seed", "grid")


def episodes(keys: jax.Array, params: env.EnvParams, policy: Policy, num_steps: int,
             policy_axis: str | None = None,
             perception: perception_model.PerceptionParams | None = None):
    """Episodes ``rollout(keys[s], params, policy, num_steps, perception)`` for every key
    [S, 2] (and every policy of a grid), batched by ``policy_axis`` (module docstring).
    Pure: jit it with num_steps and policy_axis static (:data:`compiled_episodes`)."""
    if policy_axis not in POLICY_AXES:
        raise ValueError(f"policy_axis must be one of {POLICY_AXES}, got {policy_axis!r}")

    def one(key, pol):
        traj = rollout(key, params, pol, num_steps, perception)
        return traj, trajectory_metrics(traj, params)

    if policy_axis is None:
        return jax.vmap(one, in_axes=(0, None))(keys, policy)
    if policy_axis == "seed":
        return jax.vmap(one)(keys, policy)
    over_seeds = jax.vmap(one, in_axes=(0, None))
    return jax.vmap(over_seeds, in_axes=(None, 0))(keys, policy)


compiled_episodes = jax.jit(episodes, static_argnames=("num_steps", "policy_axis"))


def perception_episodes(keys: jax.Array, params: env.EnvParams, policy: Policy,
                        num_steps: int, levels: perception_model.PerceptionParams):
    """One policy on every key at every perception level, levels with a leading [L] axis
    (:func:`jcbf.model.perception.stack_levels`) -> (Trajectory, metrics) [L, S]."""
    return jax.vmap(lambda level: episodes(keys, params, policy, num_steps,
                                           perception=level))(levels)


compiled_perception_episodes = jax.jit(perception_episodes, static_argnames="num_steps")


def fixed_cbf_rollouts(keys: jax.Array, params: env.EnvParams, cbf_params: jax.Array,
                       num_steps: int):
    """Fixed-CBF episodes: seeds [S] x parameter sets cbf_params [P, 4] -> [P, S]."""
    return episodes(keys, params, FixedCBF(cbf_params), num_steps, policy_axis="grid")


def random_cbf_rollouts(keys: jax.Array, policy_keys: jax.Array, params: env.EnvParams,
                        num_steps: int, period: int = RANDOM_CBF_PERIOD):
    """Random-CBF episodes: episode s is ``RandomCBF(policy_keys[s], period)`` on keys[s]
    -> [S]."""
    policy = RandomCBF(policy_keys, check_period(period))
    return episodes(keys, params, policy, num_steps, policy_axis="seed")


def policy_rollouts(keys: jax.Array, params: env.EnvParams, policy: Policy, num_steps: int):
    """One policy (e.g. :class:`~jcbf.policies.OnlineCBF`) on every key -> [S]."""
    return episodes(keys, params, policy, num_steps)


compiled_fixed_cbf_rollouts = jax.jit(fixed_cbf_rollouts, static_argnames="num_steps")
compiled_random_cbf_rollouts = jax.jit(random_cbf_rollouts,
                                       static_argnames=("num_steps", "period"))
compiled_policy_rollouts = jax.jit(policy_rollouts, static_argnames="num_steps")


# --- Host-side front-ends: integer seeds in, episodes of max_steps out ---------------------


def online_episodes(net_params, policy_config: PolicyConfig, params: env.EnvParams,
                    seeds: Sequence[int], deterministic: bool = True):
    """The trained online CBF on the given seeds -> (Trajectory [S], metrics [S])."""
    online = OnlineCBF(net_params=net_params, env_params=params, config=policy_config,
                       deterministic=deterministic)
    return compiled_policy_rollouts(episode_keys(seeds), params, online,
                                    num_steps=int(params.max_steps))


def random_episodes(params: env.EnvParams, seeds: Sequence[int],
                    period: int = RANDOM_CBF_PERIOD):
    """The random-CBF baseline on the given seeds, policy keys
    :func:`~jcbf.rollout.scan.random_policy_keys` -> (Trajectory [S], metrics [S])."""
    seeds = [int(s) for s in seeds]
    return compiled_random_cbf_rollouts(episode_keys(seeds), random_policy_keys(seeds), params,
                                        num_steps=int(params.max_steps), period=period)


def fixed_episodes(params: env.EnvParams, cbf_params, seeds: Sequence[int]):
    """Fixed CBFs cbf_params [P, 4] on the given seeds -> (Trajectory [P, S], metrics)."""
    return compiled_fixed_cbf_rollouts(episode_keys(seeds), params, cbf_params,
                                       num_steps=int(params.max_steps))
