"""Policies: maps ``(key, state) -> cbf_params [N, 4]`` for one environment.

* :mod:`~jcbf.policies.fixed`: the paper's baselines, :class:`FixedCBF` and
  :class:`RandomCBF`;
* :mod:`~jcbf.policies.features`: each agent's local graph (the GNN's input);
* :mod:`~jcbf.policies.gnn`: the GNN actor-critic of paper eq. (GNN);
* :mod:`~jcbf.policies.distribution`: the squashed Gaussian over CBF parameters;
* :mod:`~jcbf.policies.online`: :class:`OnlineCBF`, the trained GNN as a policy.

The architecture's config is :class:`jcbf.config.PolicyConfig`.
"""

from jcbf.policies.distribution import (
    TINY,
    component_log_prob,
    entropy,
    from_cbf_params,
    kl_divergence,
    log_det_jacobian,
    log_prob,
    log_prob_raw,
    sample,
    to_cbf_params,
)
from jcbf.policies.features import LocalGraph, local_graph
from jcbf.policies.fixed import (
    RANDOM_CBF_HIGH,
    RANDOM_CBF_LOW,
    RANDOM_CBF_PERIOD,
    FixedCBF,
    PriorityShareCBF,
    RandomCBF,
    check_period,
    fixed_cbf_params,
)
from jcbf.policies.gnn import (
    MLP,
    NUM_CBF_PARAMS,
    ActorCritic,
    GNNTrunk,
    PolicyOutput,
    actor_mean,
    apply,
    apply_graph,
    init,
)
from jcbf.policies.online import GNNDecision, OnlineCBF, decide_from_z
from jcbf.policies.outputs import action_size, cbf_params_from_z, output_fields

__all__ = [
    "MLP", "NUM_CBF_PARAMS", "RANDOM_CBF_HIGH", "RANDOM_CBF_LOW", "RANDOM_CBF_PERIOD",
    "TINY", "ActorCritic", "FixedCBF", "GNNDecision", "GNNTrunk", "LocalGraph",
    "OnlineCBF", "PolicyOutput", "PriorityShareCBF", "RandomCBF", "action_size",
    "actor_mean", "apply",
    "apply_graph", "cbf_params_from_z", "check_period",
    "component_log_prob", "decide_from_z", "entropy", "fixed_cbf_params",
    "from_cbf_params", "init", "kl_divergence", "local_graph", "log_det_jacobian", "log_prob",
    "log_prob_raw", "output_fields", "sample", "to_cbf_params",
]
