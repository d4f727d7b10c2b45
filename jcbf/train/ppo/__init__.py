"""PPO (Schulman et al., 2017) of the GNN CBF-tuning policy, the paper's trainer.

* :mod:`~jcbf.train.ppo.state`: the rollout buffer's Transition, the optimiser, the
  initial runner;
* :mod:`~jcbf.train.ppo.collect`: experience collection with auto-reset, through
  :func:`jcbf.rollout.step.policy_step`;
* :mod:`~jcbf.train.ppo.losses`: the clipped losses and GAE inputs (pure functions);
* :mod:`~jcbf.train.ppo.update`: the one jitted update, compiled ahead of time.
"""

from jcbf.train.ppo.collect import NoiseSampler, collect, warm_up
from jcbf.train.ppo.losses import (
    clipped_policy_loss,
    clipped_value_loss,
    gae_inputs,
    normalize_advantages,
    ppo_loss,
)
from jcbf.train.ppo.state import Transition, init_runner, make_optimizer
from jcbf.train.ppo.update import (
    cap_log_std,
    compile_update,
    compiled_update,
    log_std_cap,
    update,
)

__all__ = [
    "NoiseSampler", "Transition", "cap_log_std", "clipped_policy_loss",
    "clipped_value_loss", "collect", "compile_update", "compiled_update", "gae_inputs",
    "init_runner", "log_std_cap", "make_optimizer", "normalize_advantages", "ppo_loss",
    "update", "warm_up",
]
