"""The online CBF: the GNN policy retuning every agent's CBF parameters every step."""

from __future__ import annotations

from typing import Any

import jax
from flax import struct

from jcbf.config import PolicyConfig
from jcbf.model.env import EnvParams, EnvState
from jcbf.policies.distribution import sample, to_cbf_params
from jcbf.policies.gnn import apply


@struct.dataclass
class OnlineCBF:
    """The online-CBF policy for :func:`jcbf.rollout.scan.rollout`:
    ``(key, state) -> theta [N, 4]``.

    net_params: from :func:`jcbf.policies.gnn.init`; env_params: the environment's
    EnvParams (a pytree);
    config (static); deterministic (static): use the mean of z (True) or sample it.
    """

    net_params: Any
    env_params: EnvParams
    config: PolicyConfig = struct.field(pytree_node=False, default=PolicyConfig())
    deterministic: bool = struct.field(pytree_node=False, default=True)

    def __call__(self, key: jax.Array, state: EnvState, sensed=None, tables=None) -> jax.Array:
        """theta [N, 4]; sensed: each agent's view (None: the true state); tables: the
        step's neighbour tables of a capped environment (its edges; None: its own)."""
        out = apply(self.net_params, state, self.env_params, self.config, sensed, tables)
        z = out.mean if self.deterministic else sample(key, out.mean, out.log_std)
        return to_cbf_params(z)

