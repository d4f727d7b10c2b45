"""The per-step contract, written once: tables -> policy -> ``env.step``, same tables.

Every loop of the project (the episode scan, the large-team rollout, PPO's collection and
its bootstrap value, the APG window, the scale bench) calls :func:`policy_step` for one
environment (vmap it for batches), so they all share one rule: a capped environment's
neighbour tables (:mod:`jcbf.model.tables`) are computed once per state and seen by the
policy's graph, the QP rows and the collision check alike; an uncapped one builds none.

Two kinds of policy fit it (:mod:`jcbf.policies`):

* a *graph policy* (the GNN, :class:`jcbf.policies.OnlineCBF`) has ``graph_config`` (its
  :class:`~jcbf.config.PolicyConfig`) and ``decide(key, graph) -> decision`` with
  ``decision.cbf_params``: the step builds its :class:`~jcbf.policies.LocalGraph` (from
  the tables when capped, from what the agents sense when given) and returns it, so a
  trainer can store it and its loss never rebuilds a neighbourhood;
* any other policy is a callable ``(key, state, sensed=None, tables=None) -> cbf_params``
  (fixed and random CBFs) and gets no graph.

Either gives a :class:`~jcbf.model.cbf_params.CBFParams` (the gains by name, and the
outputs beyond them the policy declares in ``output_fields``) or just the gains [N, 4].

``key`` is the policy's randomness for this step and is handed to it untouched: a PRNG
key, or whatever its ``decide`` takes (PPO's sampler takes the step's normal draws).
"""

from __future__ import annotations

from typing import Any

import jax
from flax import struct

from jcbf.common.errors import InputError
from jcbf.model import env
from jcbf.model.cbf_params import CBFParams, as_cbf_params, output_fields
from jcbf.model.perception import Sensed
from jcbf.model.tables import StepTables, step_tables
from jcbf.policies import LocalGraph, local_graph


@struct.dataclass
class Step:
    """What one step of one environment gives every loop.

    state: the next EnvState; reward [N]; done []; info: ``env.step``'s dict;
    cbf_params: what the QPs used (:class:`~jcbf.model.cbf_params.CBFParams`, whatever
    form the policy gave: a plain policy may return gains [N, 4]);
    decision: the policy's own output (None for a plain policy); graph: the policy's
    LocalGraph of the state before the step (None for a plain policy); tables: the
    step's StepTables (None when the environment is not capped).
    """

    state: env.EnvState
    reward: jax.Array
    done: jax.Array
    info: dict
    cbf_params: CBFParams
    decision: Any
    graph: LocalGraph | None
    tables: StepTables | None


def env_tables(state: env.EnvState, params: env.EnvParams) -> StepTables | None:
    """The tables of `state` when `params` are capped, else None (the one guard)."""
    return None if params.tables is None else step_tables(state, params)


def is_graph_policy(policy) -> bool:
    """True for a policy that decides from a LocalGraph (has ``graph_config``)."""
    return getattr(policy, "graph_config", None) is not None


def policy_graph(state: env.EnvState, params: env.EnvParams, config,
                 sensed: Sensed | None = None, tables: StepTables | None = None
                 ) -> LocalGraph:
    """The LocalGraph a graph policy with PolicyConfig `config` sees at `state`: the
    edges of the state's own tables when `params` are capped (computed here unless
    given), so that a value of a state (PPO's bootstrap, APG's tail) sees exactly what
    the policy and the QP of that state see."""
    if tables is None:
        tables = env_tables(state, params)
    return local_graph(state, params, config, sensed, tables)


def policy_step(key, state: env.EnvState, params: env.EnvParams, policy,
                sensed: Sensed | None = None) -> Step:
    """One step of ONE environment under `policy` (module docstring): the tables once,
    the policy on them, ``env.step`` with the same tables. sensed: what each agent senses
    (:mod:`jcbf.model.perception`); the policy and the QPs read it, the dynamics the true
    state."""
    tables = env_tables(state, params)
    if is_graph_policy(policy):
        graph = local_graph(state, params, policy.graph_config, sensed, tables)
        decision = policy.decide(key, graph)
        cbf_params = decision.cbf_params
    else:
        graph, decision = None, None
        cbf_params = _call(policy, key, state, sensed, tables)
    cbf_params = as_cbf_params(cbf_params)
    declared = sorted(field.key for field in output_fields(policy))
    if sorted(cbf_params.extras) != declared:
        raise InputError.for_field(
            "output_fields", f"the policy declares {declared} but outputs "
            f"{sorted(cbf_params.extras)} beyond the gains")
    next_state, reward, done, info = env.step(state, cbf_params, params, sensed, tables)
    return Step(state=next_state, reward=reward, done=done, info=info,
                cbf_params=cbf_params, decision=decision, graph=graph, tables=tables)


def _call(policy, key, state, sensed, tables):
    """A plain policy's cbf_params, passing only what it is given (so that a policy
    ``(key, state) -> theta`` that knows neither sensing nor tables works unchanged)."""
    if tables is not None:
        return policy(key, state, tables=tables)
    if sensed is not None:
        return policy(key, state, sensed)
    return policy(key, state)
