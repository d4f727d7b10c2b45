"""A trained policy read back from a run folder: its network weights and PolicyConfig.

Only the checkpoint's ``net_params`` are restored (orbax's partial restore), against a
target built from the run's PolicyConfig and scenario by :func:`jcbf.policies.init`, so
that evaluation, the robot controller and its export read a run without building a
trainer's state: deployment sits below training.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import jax
import orbax.checkpoint as ocp

from jcbf import policies
from jcbf.common.errors import InputError
from jcbf.model import env
from jcbf.runs import checkpoint, selection
from jcbf.runs.files import read_run_config, run_scenario


def _abstract_net(run_dir: Path):
    """(abstract {"net_params": ...}, policy config) of a run's network."""
    config = read_run_config(run_dir)
    env_params = env.training_env_params(run_scenario(run_dir), config.controller)
    net = jax.eval_shape(lambda: policies.init(jax.random.PRNGKey(0), env_params,
                                               config.policy))
    return {"net_params": net}, config.policy


def _restore(mngr, step: int, abstract):
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    restore_args = jax.tree.map(lambda _: ocp.ArrayRestoreArgs(sharding=device), abstract)
    args = ocp.args.PyTreeRestore(abstract, restore_args=restore_args, partial_restore=True)
    return mngr.restore(step, args=args)["net_params"]


def _load_best(run_dir: Path, abstract):
    """The network of the run's best checkpoint (:mod:`jcbf.runs.selection`)."""
    step = selection.best_step(run_dir)
    if not (run_dir / selection.BEST_DIR).is_dir():
        raise InputError.for_field("step", f"best: '{run_dir}' has no {selection.BEST_DIR}/")
    mngr = selection.best_manager(run_dir, item_handlers=ocp.PyTreeCheckpointHandler())
    try:
        if step not in mngr.all_steps():
            raise InputError.for_field(
                "step", f"best: checkpoint {step} is not in '{mngr.directory}' (an "
                "interrupted run: resume it to replay its selection)")
        try:
            return _restore(mngr, step, abstract)
        except Exception as err:  # orbax raises many kinds for damaged files
            raise InputError(f"best checkpoint {step} in '{mngr.directory}' is unreadable "
                             f"({type(err).__name__})") from None
    finally:
        mngr.close()


def load_policy(run_dir: Path, step: int | str | None = None):
    """(net_params, policy_config, step) from a run folder's checkpoint: `step` a number,
    ``"best"`` (the best on the selection seeds, :mod:`jcbf.runs.selection`) or None (the
    newest; an unreadable newest one is skipped with a warning, as when resuming).

    Errors name the field ``step`` (the checkpoint asked for) or the run folder."""
    loading = load_policies(run_dir, [step])
    try:
        return next(loading)
    finally:
        loading.close()  # closes the checkpoint manager now, not at garbage collection


def load_policies(run_dir: Path, steps):
    """:func:`load_policy` of each of `steps` (None: the newest), one after the other,
    with one restore target for all of them."""
    run_dir = Path(run_dir)
    abstract, policy_config = _abstract_net(run_dir)
    if not (run_dir / checkpoint.CHECKPOINT_DIR).is_dir():
        raise InputError(f"'{run_dir}' has no {checkpoint.CHECKPOINT_DIR}/ folder")
    mngr = checkpoint.manager(run_dir, create=False,
                              item_handlers=ocp.PyTreeCheckpointHandler())
    try:
        available = checkpoint.available_steps(mngr)
        for step in steps:
            if step == "best":
                yield _load_best(run_dir, abstract), policy_config, selection.best_step(
                    run_dir)
                continue
            if step is not None and step not in available:
                raise InputError.for_field("step", f"{step}: no such checkpoint; "
                                           f"available: {available}")
            tries = [step] if step is not None else list(reversed(available))
            if not tries:
                raise InputError(f"no checkpoint in '{mngr.directory}'")
            for k, candidate in enumerate(tries):
                try:
                    net = _restore(mngr, candidate, abstract)
                except Exception as err:  # orbax raises many kinds for damaged files
                    if step is not None:
                        raise InputError(f"checkpoint {candidate} in '{mngr.directory}' is "
                                         f"unreadable ({type(err).__name__})") from None
                    if k == len(tries) - 1:
                        raise InputError(f"no readable checkpoint in '{mngr.directory}' "
                                         f"(tried steps {sorted(tries)})") from None
                    warnings.warn(f"checkpoint {candidate} in '{mngr.directory}' is "
                                  f"unreadable ({type(err).__name__}); trying the previous "
                                  "one", stacklevel=2)
                    continue
                yield net, policy_config, candidate
                break
    finally:
        mngr.close()
