"""Keeping the selected checkpoint (issue 24): a trust region around the best checkpoint
so far, and a rollback to it.

PPO finds narrow_passage's deconfliction and walks away from it (docs/stability): the
objective it maximises prefers the three-of-four plateau, so no change of the objective
tried there kept the peak. These two options keep it from the outside, with what the
training loop already measures: every checkpoint's mean action on the *selection* seeds
(:mod:`jcbf.runs.selection`, the experiments' search seeds; never the test seeds).

* **Anchor** (``PPOConfig.anchor_coef`` = c > 0): once a checkpoint has finished a
  selection episode, the best one so far is the anchor, and every minibatch's loss adds
  ``c KL(pi_anchor || pi)`` averaged over its active agent-steps
  (:func:`jcbf.policies.kl_divergence`, exact over the squashed CBF parameters too). The
  anchor's output on the batch is computed once per update, in :func:`anchor_outputs`.
* **Rollback** (``PPOConfig.rollback_margin`` = m): a checkpoint whose selection
  episode success is more than m below the best's is still saved and scored as it is;
  then training goes on from the best's network (actor and critic) with a fresh
  optimiser state.

What they carry lives in ``RunnerState.algo_state`` and so in every checkpoint: the
anchor network ``anchor``, ``anchor_weight`` (0 until a checkpoint has finished a
selection episode, then 1) and ``rollback`` (1 when the checkpoint just saved asked for a
rollback). The loop applies a pending rollback right after saving, and a resumed run
right after restoring (:func:`apply_rollback`), so a resumed run continues exactly as an
uninterrupted one. A fresh run's entries (:func:`jcbf.train.ppo.state.init_anchor`) hold
the initial network as a placeholder anchor, with weight 0.
"""

from __future__ import annotations

import jax
import numpy as np

from jcbf import policies as policy
from jcbf.common.arrays import masked_mean
from jcbf.config import PolicyConfig, PPOConfig
from jcbf.train.ppo.state import anchor_enabled, make_optimizer
from jcbf.train.state import RunnerState


def anchor_outputs(runner: RunnerState, graphs: policy.LocalGraph,
                   policy_config: PolicyConfig):
    """(mean, log_std) [B, N, A] of the anchor's pre-squash Gaussian on the batch's stored
    graphs (leading axis [B]), held fixed through the update's epochs."""
    out = jax.vmap(policy.apply_graph, in_axes=(None, 0, None))(
        runner.algo_state["anchor"], graphs, policy_config)
    return jax.lax.stop_gradient(out.mean), jax.lax.stop_gradient(out.log_std)


def anchor_penalty(out, anchor, mask, coef: float):
    """``coef * weight * mean over mask of KL(pi_anchor || pi)`` and the mean KL itself.

    out: the current network's PolicyOutput on the minibatch (mean, log_std [B, N, A]);
    anchor: (mean [B, N, A], log_std [B, N, A], weight []); mask [B, N]."""
    anchor_mean, anchor_log_std, weight = anchor
    kl = masked_mean(policy.kl_divergence(anchor_mean, anchor_log_std, out.mean,
                                          out.log_std), mask)
    return coef * weight * kl, kl


def _placed(value, like):
    """`value` as an array of `like`'s dtype on `like`'s devices (the compiled update
    accepts nothing else)."""
    return jax.device_put(np.asarray(value, dtype=like.dtype), like.sharding)


def after_selection(runner: RunnerState, scores: dict, best: dict, is_new_best: bool,
                    config: PPOConfig) -> RunnerState:
    """The runner to save at a checkpoint whose selection `scores` were just recorded.

    `best`: the run's best selection entry, this one included (episode_success, ...).
    A new best that finished a selection episode becomes the anchor (weight 1); a
    checkpoint more than ``rollback_margin`` below an anchored best asks for a rollback.
    """
    state = dict(runner.algo_state)
    if is_new_best and scores["episode_success"] > 0:
        state["anchor"] = runner.net_params
        state["anchor_weight"] = _placed(1.0, state["anchor_weight"])
    elif (config.rollback_margin is not None and float(state["anchor_weight"]) > 0
          and scores["episode_success"] < best["episode_success"] - config.rollback_margin):
        state["rollback"] = _placed(1.0, state["rollback"])
    return runner.replace(algo_state=state)


def apply_rollback(runner: RunnerState, config: PPOConfig) -> RunnerState:
    """`runner` itself, or when a rollback is pending, the runner that continues from the
    anchor: its network, a fresh optimiser state (Adam's moments at zero, the schedule's
    count at 0) and no rollback pending. Environments, statistics and key go on."""
    if not anchor_enabled(config) or float(runner.algo_state["rollback"]) == 0:
        return runner
    anchor = runner.algo_state["anchor"]
    fresh = make_optimizer(config).init(jax.device_get(anchor))
    opt_state = jax.tree.map(lambda new, old: jax.device_put(
        np.asarray(new, dtype=old.dtype), old.sharding), fresh, runner.opt_state)
    state = dict(runner.algo_state)
    state["rollback"] = _placed(0.0, state["rollback"])
    return runner.replace(net_params=anchor, opt_state=opt_state, algo_state=state)
