"""How big an experiment is: :class:`Scale`, its CPU and smoke-test defaults, and the
TrainConfig of an experiment's trained run."""

from __future__ import annotations

import dataclasses

from jcbf.config import PPOConfig, TrainConfig
from jcbf.paper.seeds import TRAIN_SEEDS
from jcbf.sweep import DEFAULT_GRID, DEFAULT_SEEDS

EXPERIMENT_UPDATES = 80


@dataclasses.dataclass(frozen=True)
class Scale:
    """How big an experiment is.

    updates, num_envs, num_steps: PPO training (updates of num_envs x num_steps
    environment steps); train_seeds: the PPO seeds of each learned row; curve_every: the
    learning curve's spacing (updates; every checkpoint is evaluated on the search seeds);
    seeds: episodes per seed range, the search seeds (grid search, learning curves;
    1000.. by default) and the test seeds (the reported tables; 0..), ranges that never
    overlap (:mod:`jcbf.paper.seeds`); grid: (zeta, eta) values of the fixed-CBF grid
    search; max_steps: episode cap of every evaluation episode (None: the scenario's own).
    """

    updates: int = EXPERIMENT_UPDATES
    train_seeds: tuple[int, ...] = TRAIN_SEEDS
    curve_every: int = 10
    num_envs: int = PPOConfig.num_envs
    num_steps: int = PPOConfig.num_steps
    seeds: int = DEFAULT_SEEDS
    grid: tuple[int, int] = DEFAULT_GRID
    max_steps: int | None = None


# The defaults: the paper's 20 seeds and 10 x 10 grid; 3 training seeds of jcbf.train's
# updates of 1,024 x 8 steps, EXPERIMENT_UPDATES each (0.66M env-steps, 3 to 6 minutes per
# run on 2 cores), so that `make experiments` fits in 2 hours there.
CPU_SCALE = Scale()
# --quick: a smoke test, seconds of compute after compilation.
QUICK_SCALE = Scale(updates=2, train_seeds=(0,), curve_every=1, num_envs=4, num_steps=8,
                    seeds=2, grid=(2, 2), max_steps=20)


def train_config(scenario: str, scale: Scale, seed: int = 0) -> TrainConfig:
    """The TrainConfig of an experiment's run: jcbf.train's defaults (reward shaping
    included) with the scale's updates / num_envs / num_steps, no evaluation at the end
    (the experiment evaluates)."""
    # The configs validate every field (an InputError names the one at fault).
    ppo = dataclasses.replace(PPOConfig(), num_envs=scale.num_envs, num_steps=scale.num_steps)
    return dataclasses.replace(TrainConfig(), scenario=scenario, scenario_file=None,
                               seed=seed, updates=scale.updates, eval_episodes=0, ppo=ppo)
