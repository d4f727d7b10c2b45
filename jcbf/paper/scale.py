"""How big an experiment is: :class:`Scale`, its CPU and smoke-test defaults, and the
TrainConfig of an experiment's trained run."""

from __future__ import annotations

import dataclasses

from jcbf.config import PPOConfig, TrainConfig
from jcbf.sweep import DEFAULT_GRID, DEFAULT_SEEDS


@dataclasses.dataclass(frozen=True)
class Scale:
    """How big an experiment is.

    updates, num_envs, num_steps: PPO training (updates of num_envs x num_steps
    environment steps); seeds: evaluation episodes per method (seeds 0..seeds-1 unless a
    script says otherwise); grid: (zeta, eta) values of the fixed-CBF grid search;
    max_steps: episode cap of every evaluation episode (None: the scenario's own).
    """

    updates: int = TrainConfig.updates
    num_envs: int = PPOConfig.num_envs
    num_steps: int = PPOConfig.num_steps
    seeds: int = DEFAULT_SEEDS
    grid: tuple[int, int] = DEFAULT_GRID
    max_steps: int | None = None


# The defaults: the paper's 20 seeds and 10 x 10 grid, and the CPU training of
# jcbf.train (updates of 1,024 x 8 steps, a few minutes per run on 2 cores).
CPU_SCALE = Scale()
# --quick: a smoke test, seconds of compute after compilation.
QUICK_SCALE = Scale(updates=2, num_envs=4, num_steps=8, seeds=2, grid=(2, 2), max_steps=20)


def train_config(scenario: str, scale: Scale, seed: int = 0) -> TrainConfig:
    """The TrainConfig of an experiment's run: jcbf.train's defaults (reward shaping
    included) with the scale's updates / num_envs / num_steps, no evaluation at the end
    (the experiment evaluates)."""
    # The configs validate every field (an InputError names the one at fault).
    ppo = dataclasses.replace(PPOConfig(), num_envs=scale.num_envs, num_steps=scale.num_steps)
    return dataclasses.replace(TrainConfig(), scenario=scenario, scenario_file=None,
                               seed=seed, updates=scale.updates, eval_episodes=0, ppo=ppo)
