"""Analytic policy gradients through env.step and the QP's KKT gradient (``--algo apg``),
a short-horizon actor-critic in the manner of SHAC (Xu et al., ICLR 2022); see
:mod:`jcbf.train.apg.update`."""

from jcbf.train.apg.update import (
    apg_update,
    compile_apg_update,
    compiled_apg_update,
    critic_loss,
    degenerate_active_set,
    informativeness,
    init_apg_runner,
    merge_params,
    optimizers,
    split_params,
)

__all__ = [
    "apg_update", "compile_apg_update", "compiled_apg_update", "critic_loss",
    "degenerate_active_set", "informativeness", "init_apg_runner", "merge_params",
    "optimizers", "split_params",
]
