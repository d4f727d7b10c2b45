"""The GNN's building blocks, shared by its trunks (:mod:`jcbf.policies.gnn`) and the pair
share network (:mod:`jcbf.policies.shares`)."""

from __future__ import annotations

import flax.linen as nn

hidden_init = nn.initializers.lecun_normal()
# Output heads: 1% of LeCun scale, so that an untrained head outputs ~0 (the actor's mean
# of z, theta ~ (1, 1, 1.5, 1.5); a share logit, s ~ 1/2).
small_init = nn.initializers.variance_scaling(1e-4, "fan_in", "truncated_normal")


class MLP(nn.Module):
    """``layers`` Dense(hidden) + tanh layers."""

    hidden: int
    layers: int

    @nn.compact
    def __call__(self, x):
        for k in range(self.layers):
            x = nn.tanh(nn.Dense(self.hidden, kernel_init=hidden_init, name=f"dense_{k}")(x))
        return x
