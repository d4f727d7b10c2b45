"""Training checkpoints: an orbax ``CheckpointManager`` over the whole ``RunnerState``.

A checkpoint is written to a temporary folder and renamed into place when complete
(orbax's atomic commit), so an interrupted save never replaces the last good one. On
restore, a latest checkpoint that cannot be read (e.g. truncated files) is reported with
a warning and the one before it is used.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import jax
import orbax.checkpoint as ocp

from jcbf.common.errors import InputError

CHECKPOINT_DIR = "checkpoints"


def manager(run_dir: str | Path, max_to_keep: int = 3, create: bool = True,
            item_handlers=None) -> ocp.CheckpointManager:
    """The CheckpointManager of a run folder (its ``checkpoints/`` subfolder);
    item_handlers: orbax's, for a partial restore (:mod:`jcbf.runs.policy`)."""
    directory = Path(run_dir).resolve() / CHECKPOINT_DIR
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create,
                                           enable_async_checkpointing=False)
    return ocp.CheckpointManager(directory, options=options, item_handlers=item_handlers)


def save(mngr: ocp.CheckpointManager, step: int, runner) -> None:
    """Save `runner` as checkpoint `step` (blocking: the files are complete on return)."""
    mngr.save(step, args=ocp.args.StandardSave(runner), force=True)
    mngr.wait_until_finished()


def available_steps(mngr: ocp.CheckpointManager) -> list[int]:
    return sorted(mngr.all_steps())


def _abstract(target):
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, target)


def restore_step(mngr: ocp.CheckpointManager, step: int, target):
    """(step, runner) of checkpoint `step`; InputError when it cannot be read."""
    try:
        return step, mngr.restore(step, args=ocp.args.StandardRestore(_abstract(target)))
    except Exception as err:
        raise InputError(f"checkpoint {step} in '{mngr.directory}' is unreadable "
                         f"({type(err).__name__})") from None


def restore_latest(mngr: ocp.CheckpointManager, target):
    """(step, runner) of the newest readable checkpoint, shaped and placed like `target`.

    Falls back to older checkpoints, with a warning, when the newest cannot be read.
    Raises InputError when there is no readable checkpoint at all.
    """
    steps = available_steps(mngr)
    if not steps:
        raise InputError(f"no checkpoint to resume from in '{mngr.directory}'")
    abstract = _abstract(target)
    for step in reversed(steps):
        try:
            runner = mngr.restore(step, args=ocp.args.StandardRestore(abstract))
        except Exception as err:  # orbax raises many kinds of errors for damaged files
            warnings.warn(f"checkpoint {step} in '{mngr.directory}' is unreadable "
                          f"({type(err).__name__}: {str(err).splitlines()[0][:200]}); "
                          "trying the previous one", stacklevel=2)
            continue
        return step, runner
    raise InputError(f"no readable checkpoint in '{mngr.directory}' (tried steps {steps})")


def has_checkpoints(run_dir: Path) -> bool:
    """Whether the run folder holds at least one checkpoint."""
    if not (run_dir / CHECKPOINT_DIR).is_dir():
        return False
    return bool(available_steps(manager(run_dir, create=False)))
