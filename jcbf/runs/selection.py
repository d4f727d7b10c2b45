"""Checkpoint selection: every checkpoint of a run plays held-out *selection* seeds, and
the run folder records the ``best`` one and the ``last`` one.

With ``TrainConfig.select_episodes = S`` the training loop plays the mean action of each
checkpoint on seeds :data:`SELECTION_FIRST_SEED` .. +S-1 (the experiments' search seeds:
never the test seeds 0..) and calls :func:`record`. ``selection.json`` keeps every
checkpoint's scores, and the ``best`` (:func:`score`: episode success, then fewer deep
collisions, then the earlier update) and ``last`` steps; the best checkpoint's network
is also saved in ``best_checkpoint/`` (orbax, one kept), so that the run's checkpoint
rotation can never delete it. ``jcbf.evaluate``, ``jcbf.export`` and the robot take
``--step best|last|N`` (:func:`parse_step`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from jcbf.common.errors import InputError
from jcbf.common.files import write_json
from jcbf.config import PolicyConfig
from jcbf.model import env
from jcbf.rollout.runner import online_episodes

SELECTION_FILE = "selection.json"
BEST_DIR = "best_checkpoint"
# The experiments' search seeds start here (jcbf.paper.seeds); test seeds are 0...
SELECTION_FIRST_SEED = 1000
STEP_NAMES = ("best", "last")
# What a checkpoint's selection entry holds: the means over the selection episodes.
SCORE_METRICS = ("episode_success", "success", "deep_collisions", "spl", "pct_speed")


def selection_seeds(count: int) -> list[int]:
    return list(range(SELECTION_FIRST_SEED, SELECTION_FIRST_SEED + int(count)))


def score(entry: Mapping[str, float]) -> tuple[float, float, float]:
    """The selection criterion, larger is better: episode success, then fewer deep
    collisions, then the earlier update (the first time a quality is reached)."""
    return (float(entry["episode_success"]), -float(entry["deep_collisions"]),
            -float(entry["step"]))


def play_checkpoint(net_params, policy_config: PolicyConfig, env_params: env.EnvParams,
                    seeds: Sequence[int]) -> dict[str, float]:
    """The mean action on `seeds`: :data:`SCORE_METRICS`, each the mean over the seeds."""
    _, per_episode = jax.device_get(online_episodes(net_params, policy_config, env_params,
                                                    seeds))
    return {m: float(np.mean(per_episode[m])) for m in SCORE_METRICS}


def read_selection(run_dir: str | Path) -> dict[str, Any] | None:
    """The run's selection.json, or None when the run does not select."""
    path = Path(run_dir) / SELECTION_FILE
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"'{path}' is unreadable ({type(err).__name__})") from None


def _best_manager(run_dir: Path, create: bool = True) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=1, create=create,
                                           enable_async_checkpointing=False)
    return ocp.CheckpointManager(Path(run_dir).resolve() / BEST_DIR, options=options)


def record(run_dir: str | Path, step: int, scores: Mapping[str, float], net_params,
           seeds: Sequence[int]) -> bool:
    """Add checkpoint `step`'s scores to selection.json (replacing a stale entry of the
    same or a later step, left by an interrupted run), and save its network in
    best_checkpoint/ when it is the new best. Returns whether it is."""
    run_dir = Path(run_dir)
    saved = read_selection(run_dir) or {}
    entries = [e for e in saved.get("checkpoints", []) if int(e["step"]) < int(step)]
    entry = {"step": int(step), **{k: float(v) for k, v in scores.items()}}
    entries.append(entry)
    previous = saved.get("best")
    best = max(entries, key=score)
    is_new = best is entry and previous != entry["step"]
    if is_new:
        mngr = _best_manager(run_dir)
        try:
            mngr.save(int(step), args=ocp.args.StandardSave({"net_params": net_params}),
                      force=True)
            mngr.wait_until_finished()
        finally:
            mngr.close()
    write_json(run_dir / SELECTION_FILE, {
        "criterion": "episode success, then fewer deep collisions, then the earlier step",
        "seeds": [int(s) for s in seeds], "metrics": "means over the seeds, mean action",
        "checkpoints": entries, "best": int(best["step"]), "last": int(entries[-1]["step"])})
    return is_new


def truncate(run_dir: str | Path, step: int) -> None:
    """Drop the selection entries after `step` (a resumed run replays them)."""
    saved = read_selection(run_dir)
    if saved is None:
        return
    entries = [e for e in saved["checkpoints"] if int(e["step"]) <= int(step)]
    saved["checkpoints"] = entries
    if entries:
        saved["last"] = int(entries[-1]["step"])
        saved["best"] = int(max(entries, key=score)["step"])
    write_json(Path(run_dir) / SELECTION_FILE, saved)


def best_step(run_dir: str | Path) -> int:
    """The step of the run's best checkpoint; InputError naming ``step`` when the run
    recorded no selection (trained without select_episodes)."""
    saved = read_selection(run_dir)
    if saved is None or not saved.get("checkpoints"):
        raise InputError.for_field("step", f"best: '{run_dir}' has no {SELECTION_FILE} "
                                   "(train with --select-episodes to record one)")
    return int(saved["best"])


def best_manager(run_dir: str | Path, item_handlers=None) -> ocp.CheckpointManager:
    """The manager of best_checkpoint/ (for :func:`jcbf.runs.policy.load_policies`)."""
    options = ocp.CheckpointManagerOptions(max_to_keep=1, create=False,
                                           enable_async_checkpointing=False)
    return ocp.CheckpointManager(Path(run_dir).resolve() / BEST_DIR, options=options,
                                 item_handlers=item_handlers)
