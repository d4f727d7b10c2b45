"""Evolution strategies on the deployed controller (``--algo es``).

PPO improves the *sampled* policy and APG follows the gradient of the reward's smooth
part; on narrow_passage both walk away from the mean action's solution
(docs/stability). This trainer optimises what the experiments score, directly: the mean
action's episodes. Each update (Salimans et al., *Evolution Strategies as a Scalable
Alternative to Reinforcement Learning*, 2017):

1. draws P/2 Gaussian directions d_i over the actor's mean-head parameters and the
   learned shares' (the ``PERTURBED`` groups; the log-std and the critic play no part in
   the mean action) and
   plays theta + sigma d and theta - sigma d (antithetic pairs);
2. every member plays the same K fresh episodes (common random numbers: a difference in
   fitness is the perturbation's, not the layout's) with the mean action, all P x K in one
   vmapped program (:func:`jcbf.rollout.runner.episodes`);
3. scores member i by :func:`fitness` (what the experiments score, plus the distance
   still to go as a tie-breaker) averaged over its K episodes, replaces the scores by
   their centred ranks (:func:`centred_ranks`; invariant to the fitness' scale and robust
   to its outliers), and estimates the ascent direction
   ``g = 1 / (P sigma) sum_i rank_i d_i``;
4. takes one Adam step along g.

The runner is a :class:`~jcbf.train.state.RunnerState` like the other trainers', so
checkpoints, selection, resume and ``--init-from`` work unchanged; its env_state holds
P x K reset environments that the update does not read (each update resets its own
episodes from the runner's key).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from jcbf import policies as policy
from jcbf.config import ESConfig, PolicyConfig
from jcbf.model import env
from jcbf.rollout import geodesic
from jcbf.rollout.runner import episodes
from jcbf.train.compile import compile_cached
from jcbf.train.episodes import zero_stats
from jcbf.train.state import RunnerState, fresh_runner_program, reset_environments

# The parameter groups of jcbf.policies.gnn.ActorCritic that make the mean action, and
# the learned shares' g (its own group, present only with the "share" output): ES plays
# the deterministic controller, so it trains the shares as it trains the mean head.
PERTURBED = ("actor", "actor_mean", "share")
# The fitness' weights on SPL and on the distance still to go: tie-breakers among members
# that finish equally often (the distance also gives a signal when no agent arrives).
SPL_WEIGHT = 0.1
REMAINING_WEIGHT = 0.1


def mean_head(net_params) -> dict:
    """The perturbed subtree {group: params} of the flax variables."""
    return {k: v for k, v in net_params["params"].items() if k in PERTURBED}


def with_mean_head(net_params, head: dict):
    return {**net_params, "params": {**net_params["params"], **head}}


def _mean_fraction(end, start, env_params: env.EnvParams):
    """The real agents' mean of end / start distances [N], []."""
    fraction = end / jnp.maximum(start, 1e-6)
    mask = env_params.agent_mask
    return jnp.sum(jnp.where(mask, fraction, 0.0)) / jnp.maximum(jnp.sum(mask), 1)


def remaining(traj, env_params: env.EnvParams):
    """The real agents' mean distance to the goal at the episode's end over the distance
    at its start, [] (0: all arrived, 1: no progress)."""
    start = jnp.linalg.norm(traj.positions[0] - traj.goals, axis=-1)
    end = jnp.linalg.norm(traj.positions[-1] - traj.goals, axis=-1)
    return _mean_fraction(end, start, env_params)


def geodesic_fields(starts, goals, obstacles, env_params: env.EnvParams, size: int):
    """Each agent's geodesic distance field to its goal (:mod:`jcbf.rollout.geodesic`)
    for one layout: starts and goals [N, 2], obstacles [M, 2] -> a DistanceField with
    values [N, size, size], the agent's radius as the clearance, over the box of the
    layout."""
    lower, upper = geodesic.layout_box(jnp.concatenate([starts, goals]), obstacles,
                                       env_params.obstacle_radii, env_params.obstacle_mask)
    return jax.vmap(lambda goal, radius: geodesic.distance_field(
        goal, obstacles, env_params.obstacle_radii, env_params.obstacle_mask, radius,
        lower, upper, size=size))(goals, env_params.agent_radii)


def geodesic_remaining(fields, starts, ends, goals, env_params: env.EnvParams):
    """:func:`remaining` with geodesic distances: the real agents' mean distance to the
    goal around the obstacles at the end [N, 2] over that at the start [N, 2], []."""
    along = jax.vmap(geodesic.geodesic_distance)
    return _mean_fraction(along(fields, ends, goals), along(fields, starts, goals),
                          env_params)


def fitness(metrics: dict, collision_weight: float):
    """Per-episode fitness [...] from the DESIGN-2 metrics of
    :func:`jcbf.rollout.scan.trajectory_metrics` and ``remaining`` (:func:`remaining`):
    ``episode_success + success + 0.1 spl - 0.1 remaining - collision_weight
    [deep_collisions > 0]`` (every agent home counts twice: once as the episode's success,
    once in the share of agents reaching)."""
    deep = (metrics["deep_collisions"] > 0).astype(jnp.float32)
    return (metrics["episode_success"] + metrics["success"] + SPL_WEIGHT * metrics["spl"]
            - REMAINING_WEIGHT * metrics["remaining"] - collision_weight * deep)


def centred_ranks(scores: jax.Array) -> jax.Array:
    """Ranks of scores [P] mapped to [-0.5, 0.5] (ties share their mean rank; all equal:
    all 0)."""
    below = jnp.sum(scores[None, :] < scores[:, None], axis=1)
    equal = jnp.sum(scores[None, :] == scores[:, None], axis=1)
    rank = below + 0.5 * (equal - 1)  # 0 .. P-1
    return rank / jnp.maximum(scores.shape[0] - 1, 1) - 0.5


def ascent_direction(scores: jax.Array, directions: jax.Array, sigma: float) -> jax.Array:
    """The rank-based ES estimate of the fitness' ascent direction [D] from the scores [P]
    of the members theta + sigma directions[i] (directions [P, D], antithetic or not):
    ``sum_i centred_rank_i directions_i / (P sigma)``."""
    return centred_ranks(scores) @ directions / (directions.shape[0] * sigma)


def optimizer(config: ESConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def init_es_runner(key: jax.Array, env_params: env.EnvParams, config: ESConfig,
                   policy_config: PolicyConfig) -> RunnerState:
    """Fresh network and Adam state of its mean head; P x K reset environments kept only
    so that the runner has the shape every trainer's has (the update does not read them)."""
    _, key_env, _ = jax.random.split(key, 3)
    env_state = reset_environments(key_env, env_params, config.population * config.episodes)
    return _fresh_runner(key, env_state, env_params, config, policy_config)


def _init(key, env_state, env_params, config: ESConfig, policy_config: PolicyConfig):
    """init_es_runner around its reset environments (one program)."""
    key_net, _, key_run = jax.random.split(key, 3)
    net_params = policy.init(key_net, env_params, policy_config)
    num = config.population * config.episodes
    return RunnerState(net_params=net_params, opt_state=optimizer(config).init(
                           mean_head(net_params)),
                       env_state=env_state,
                       stats=zero_stats(num, env_params.num_agents, whole=False),
                       key=key_run, update=jnp.zeros((), jnp.int32))


_fresh_runner = fresh_runner_program(_init)


def es_update(runner: RunnerState, env_params: env.EnvParams, config: ESConfig,
              policy_config: PolicyConfig):
    """One ES update (module docstring) -> (runner, metrics of scalars: the population's
    fitness mean and max and the means over its P x K episodes). Jit with config
    (horizon resolved) and policy_config static (:data:`compiled_es_update`)."""
    key, key_dirs, key_episodes = jax.random.split(runner.key, 3)
    head = mean_head(runner.net_params)
    flat, unravel = ravel_pytree(head)
    half = jax.random.normal(key_dirs, (config.population // 2, flat.size), flat.dtype)
    directions = jnp.concatenate([half, -half])  # [P, D]
    keys = jax.random.split(key_episodes, config.episodes)

    def play(direction):
        net = with_mean_head(runner.net_params, unravel(flat + config.sigma * direction))
        member = policy.OnlineCBF(net, env_params, policy_config, deterministic=True)
        traj, metrics = episodes(keys, env_params, member, config.horizon)  # [K]
        metrics = {**metrics, "remaining": jax.vmap(lambda t: remaining(t, env_params))(traj)}
        return metrics, (traj.positions[:, 0], traj.positions[:, -1], traj.goals,
                         traj.obstacles)

    metrics, (starts, ends, goals, obstacles) = jax.vmap(play)(directions)  # [P, K, ...]
    if config.distance == "geodesic":
        # Every member plays the same K layouts (the same reset keys): one field per
        # episode and agent, from the first member's layouts, serves all P.
        fields = jax.vmap(lambda s, g, o: geodesic_fields(s, g, o, env_params,
                                                          config.geodesic_grid))(
            starts[0], goals[0], obstacles[0])
        per_episode = jax.vmap(lambda f, s, e, g: geodesic_remaining(f, s, e, g, env_params))
        metrics["remaining"] = jax.vmap(per_episode, in_axes=(None, 0, 0, 0))(
            fields, starts, ends, goals)
    scores = jnp.mean(fitness(metrics, config.collision_weight), axis=1)  # [P]
    ascent = unravel(ascent_direction(scores, directions, config.sigma))
    # Adam minimises: the descent direction is -ascent.
    updates, opt_state = optimizer(config).update(jax.tree.map(jnp.negative, ascent),
                                                  runner.opt_state, head)
    net_params = with_mean_head(runner.net_params, optax.apply_updates(head, updates))
    runner = runner.replace(net_params=net_params, opt_state=opt_state, key=key,
                            update=runner.update + 1)
    mean = lambda name: jnp.mean(metrics[name])
    num_agents = jnp.maximum(jnp.sum(env_params.agent_mask), 1)
    out = {"fitness_mean": jnp.mean(scores), "fitness_max": jnp.max(scores),
           "fitness_spread": jnp.std(scores),
           "ascent_norm": optax.tree.norm(ascent),
           "episodes": jnp.asarray(config.population * config.episodes, jnp.float32),
           "episode_return": mean("return"), "episode_success": mean("episode_success"),
           "success": mean("success"), "spl": mean("spl"), "pct_speed": mean("pct_speed"),
           "remaining": mean("remaining"),
           "deep_collisions": mean("deep_collisions"),
           "infeasible_rate": mean("infeasible_rate"),
           # Overlapping agent-steps per agent-step of the episodes played.
           "collision_rate": mean("collisions") / (config.horizon * num_agents)}
    return runner, out


compiled_es_update = jax.jit(es_update, static_argnames=("config", "policy_config"))


def compile_es_update(runner: RunnerState, env_params: env.EnvParams, config: ESConfig,
                      policy_config: PolicyConfig):
    """(executable, compile seconds), ahead of time and cached per process
    (:func:`jcbf.train.compile.compile_cached`); config.horizon must be resolved."""
    if config.horizon is None:
        raise ValueError("ESConfig.horizon must be resolved (resolve_horizon) before "
                         "compiling")
    return compile_cached(compiled_es_update, runner, env_params, config, policy_config)


def resolve_horizon(config: ESConfig, env_params: env.EnvParams) -> ESConfig:
    """`config` with horizon the scenario's max_steps when it is None."""
    if config.horizon is not None:
        return config
    return dataclasses.replace(config, horizon=int(env_params.max_steps))
