"""The online CBF: the GNN policy retuning every agent's CBF parameters every step."""

from __future__ import annotations

from typing import Any

import jax
from flax import struct

from jcbf.config import PolicyConfig
from jcbf.model.env import EnvParams, EnvState
from jcbf.policies.distribution import log_prob_raw, sample
from jcbf.policies.features import LocalGraph, local_graph
from jcbf.policies.gnn import PolicyOutput, apply_graph
from jcbf.policies.outputs import cbf_params_from_z, output_fields


@struct.dataclass
class GNNDecision:
    """One step's decision of the GNN for every agent of ONE environment.

    cbf_params: what the QPs use, gains [N, 4] (the paper's head) or a CBFParams with
    the declared outputs (:mod:`jcbf.policies.outputs`); output: the network's
    PolicyOutput (mean, log_std, values); z [N, A]: the pre-squash action; log_prob [N]:
    log density of z
    (:func:`jcbf.policies.distribution.log_prob_raw`)."""

    cbf_params: jax.Array
    output: PolicyOutput
    z: jax.Array
    log_prob: jax.Array


def decide_from_z(output: PolicyOutput, z: jax.Array,
                  config: PolicyConfig = PolicyConfig()) -> GNNDecision:
    """The decision of pre-squash action z [N, A] under `output`."""
    return GNNDecision(cbf_params=cbf_params_from_z(z, config, output.pair_logits),
                       output=output, z=z,
                       log_prob=log_prob_raw(z, output.mean, output.log_std))


@struct.dataclass
class OnlineCBF:
    """The online-CBF policy: ``(key, state) -> theta [N, 4]``, and a graph policy of
    :func:`jcbf.rollout.step.policy_step` (``graph_config``, ``decide``).

    net_params: from :func:`jcbf.policies.gnn.init`; env_params: the environment's
    EnvParams (a pytree);
    config (static); deterministic (static): use the mean of z (True) or sample it.
    """

    net_params: Any
    env_params: EnvParams
    config: PolicyConfig = struct.field(pytree_node=False, default=PolicyConfig())
    deterministic: bool = struct.field(pytree_node=False, default=True)

    @property
    def graph_config(self) -> PolicyConfig:
        return self.config

    @property
    def output_fields(self) -> tuple:
        """The outputs beyond the gains (:func:`jcbf.policies.outputs.output_fields`)."""
        return output_fields(self.config)

    def decide(self, key: jax.Array, graph: LocalGraph) -> GNNDecision:
        """The decision on a LocalGraph: the mean of z, or a sample drawn with `key`."""
        out = apply_graph(self.net_params, graph, self.config)
        z = out.mean if self.deterministic else sample(key, out.mean, out.log_std)
        return decide_from_z(out, z, self.config)

    def __call__(self, key: jax.Array, state: EnvState, sensed=None, tables=None) -> jax.Array:
        """theta [N, 4] (or a CBFParams with the declared outputs); sensed: each agent's
        view (None: the true state); tables: the step's neighbour tables of a capped
        environment (its edges; None: its own)."""
        graph = local_graph(state, self.env_params, self.config, sensed, tables)
        return self.decide(key, graph).cbf_params
