"""Every typed configuration of the project, defined once, with the paper's defaults.

* :class:`SolverConfig`, :class:`ControllerConfig`: the model (DESIGN 1);
* :class:`PolicyConfig`: the GNN's architecture (:mod:`jcbf.policies`);
* :class:`PPOConfig`, :class:`TrainConfig`: a training run (:mod:`jcbf.train`).

They are frozen dataclasses: plain Python, hashable, safe to close over or mark static
under ``jit``. :class:`jcbf.model.env.EnvParams` carries the controller's floats as
arrays, so that a parameter sweep is a ``vmap``. Every field is validated on
construction; an invalid one raises :class:`~jcbf.common.errors.InputError` (a
``ValueError``) that names the field. A run writes its resolved config next to its
outputs (:func:`dump_config`); :func:`train_config_from_dict` reads it back.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

from jcbf.common.errors import InputError
from jcbf.common.validate import check_int, check_number, check_seed

# CBF parameter ranges (DESIGN 1): zeta in [0.1, 10], eta in [1, 2].
ZETA_RANGE = (0.1, 10.0)
ETA_RANGE = (1.0, 2.0)
# Order of the four CBF parameters everywhere in the project (arrays [..., 4]).
CBF_PARAM_NAMES = ("zeta_a", "zeta_o", "eta_a", "eta_o")

SOLVERS = ("osqp", "exact")
# How an agent's CBF row treats a neighbouring agent (ControllerConfig.neighbour_model).
NEIGHBOUR_MODELS = ("velocity", "reciprocal")
# How the capped neighbour tables are searched (ControllerConfig.neighbour_backend; see
# jcbf.model.neighbours): dense top_k over all pairs, or a cell list.
NEIGHBOUR_BACKENDS = ("dense", "cells")
# How the GNN aggregates its messages over an agent's neighbours (PolicyConfig).
AGGREGATIONS = ("sum", "mean", "attention")
# What the GNN may output per agent (PolicyConfig.outputs): "gains", the paper's four
# class-K gains, always first; "margin" (issue 27), a radius margin in [0, margin_max]
# metres that the agent's own QP rows add to its radius; "target" (issue 26), a 2-D
# offset w_i, |w_i| <= target_max metres, of the point its CLF row steers to
# (jcbf.policies.outputs); "share" (issue 26), learned pairwise responsibility shares
# s_ij + s_ji <= 1 in the reciprocal agent rows (jcbf.policies.shares).
POLICY_OUTPUTS = ("gains", "margin", "target", "share")
# The collision penalty of training runs (TrainConfig); the paper's reward (and so
# ControllerConfig's default) has none. Why: README, Training, "Reward shaping".
TRAIN_COLLISION_PENALTY = 5.0
# What PPO maximises (PPOConfig.objective): the team return (the paper's) or each agent's.
OBJECTIVES = ("team", "individual")
# Training algorithms (TrainConfig.algo): PPO (the paper's RL) or analytic policy
# gradients through the differentiable environment and QP (jcbf.train.apg).
ALGOS = ("ppo", "apg", "es")


def _check_number(name: str, value: Any, minimum: float, inclusive: bool = True) -> None:
    """:func:`~jcbf.common.validate.check_number` for a field, which keeps its value as
    given: so a string, which check_number would parse, is refused too."""
    if isinstance(value, str):
        raise InputError.for_field(name, f"must be a number, got {value!r}")
    check_number(name, value, minimum, inclusive)


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """Which QP solver to use and its settings. Static under jit (hashable).

    ``exact`` (the default) is the finite active-set solver of :mod:`jcbf.model.qp.exact`;
    ``osqp`` is jaxopt's BoxOSQP, the generic reference. ``tol``, ``maxiter`` and
    ``check_infeasibility`` apply to osqp only.
    """

    name: str = "exact"
    tol: float = 1e-3
    maxiter: int = 4000
    check_infeasibility: bool = True

    def __post_init__(self):
        if self.name not in SOLVERS:
            raise InputError.for_field("solver",
                                       f"must be one of {SOLVERS}, got {self.name!r}")


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Constants of the model (DESIGN 1); defaults reproduce the paper.

    Units: metres, seconds, metres per second.
    """

    dt: float = 0.05  # s per step
    u_max: float = 0.5  # m/s, per axis
    sigma: float = 2.0  # m, sensing radius
    xi: float = 10.0  # slack weight in the QP objective
    eps: float = 1.0  # CLF decay rate
    goal_tol: float = 0.1  # m
    beta: float = 1.0  # weight of the infeasibility penalty in the reward
    # Optional shaping (DESIGN 1), off in the paper's reward: subtracted from an agent's
    # reward on every step that ends with it overlapping another agent or an obstacle.
    # Training turns it on (TrainConfig's controller: TRAIN_COLLISION_PENALTY).
    collision_penalty: float = 0.0
    # Optional team-completion shaping (issue 24), off in the paper's reward:
    # completion_bonus is added to the team's reward on the step its last agent reaches
    # (split evenly over the agents reaching on that step); unfinished_cost is subtracted
    # from every agent's reward on every step it starts away from its goal.
    completion_bonus: float = 0.0
    unfinished_cost: float = 0.0
    # Where a learned CLF-target offset w_i (PolicyConfig.outputs "target", issue 26) is
    # switched off: the CLF row steers to d_i + f w_i with f = clip(|p_i - d_i| / r - 1,
    # 0, 1), r = target_fade metres, so within r of its goal an agent's CLF row is the
    # paper's, whatever the network outputs, and the offset ramps in fully by 2 r.
    # 0 (the default): f = 1 everywhere (the offset as output).
    target_fade: float = 0.0
    # Tie-breaking (issue 24): every robot draws a priority in [0, 1) at reset and
    # broadcasts it with its state, as the paper's communication model allows; a policy
    # with PolicyConfig.priority_input sees prio_j - prio_i on each neighbour's edge.
    draw_priorities: bool = False
    # "velocity" (DESIGN 1, the paper): agent i predicts that neighbour j keeps its last
    # velocity v_j and takes the whole barrier decrease, 2 (p_i - p_j)^T (u_i - v_j) >=
    # -zeta_a h^eta_a. "reciprocal": no prediction, each agent of a pair takes half,
    # 2 (p_i - p_j)^T u_i >= -zeta_a h^eta_a / 2 (the switchable remedy of README, Safety).
    neighbour_model: str = "velocity"
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    # The capped QP (issue 14): each agent's QP keeps rows for its K_a agent and K_o
    # obstacle neighbours of smallest clearance only, R = 1 + K_a + K_o + 4 rows, from one
    # neighbour table per step (jcbf.model.neighbours) that the policy shares. None (the
    # default, DESIGN 1): a row for every neighbour within sigma (N + M masked rows).
    # Capping is an approximation; every solve is certified against the dropped rows.
    qp_agent_rows: int | None = None
    qp_obstacle_rows: int | None = None
    # The table search (NEIGHBOUR_BACKENDS) and, for "cells", agents (obstacles) per cell;
    # None = max(8, 2 K).
    neighbour_backend: str = "dense"
    cell_capacity: int | None = None

    def __post_init__(self):
        if (self.qp_agent_rows is None) != (self.qp_obstacle_rows is None):
            raise InputError.for_field(
                "qp_agent_rows", "and qp_obstacle_rows must both be None (all rows) or both "
                f"integers >= 1, got {self.qp_agent_rows!r} and {self.qp_obstacle_rows!r}")
        for name in ("qp_agent_rows", "qp_obstacle_rows", "cell_capacity"):
            if getattr(self, name) is not None:
                check_int(name, getattr(self, name), 1)
        if self.neighbour_backend not in NEIGHBOUR_BACKENDS:
            raise InputError.for_field(
                "neighbour_backend",
                f"must be one of {NEIGHBOUR_BACKENDS}, got {self.neighbour_backend!r}")
        for name in ("dt", "u_max", "sigma", "xi", "eps", "goal_tol"):
            _check_number(name, getattr(self, name), 0.0, inclusive=False)
        _check_number("beta", self.beta, 0.0)
        if self.neighbour_model not in NEIGHBOUR_MODELS:
            raise InputError.for_field(
                "neighbour_model",
                f"must be one of {NEIGHBOUR_MODELS}, got {self.neighbour_model!r}")
        for name in ("collision_penalty", "completion_bonus", "unfinished_cost",
                     "target_fade"):
            _check_number(name, getattr(self, name), 0.0)
        if not isinstance(self.draw_priorities, bool):
            raise InputError.for_field("draw_priorities",
                                       f"must be a bool, got {self.draw_priorities!r}")


DROP_FALLBACKS = ("zero_velocity", "reciprocal")


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """What each robot *senses* of its neighbours and obstacles (never the true state):
    the perception models of the robustness evaluation (README, Robustness). The
    defaults are perfect, instant sensing, which changes nothing, bit for bit.

    position_noise, velocity_noise: std of independent Gaussian noise (m, m/s) on every
    sensed neighbour position and velocity and obstacle centre, per observer and step;
    delay: neighbours' positions and velocities are `delay` steps old (the robot's own
    state is current); drop: probability that a neighbour's message is lost in a step,
    per observer and neighbour: its position is still sensed, its velocity is not, and
    `drop_fallback` decides that row: "zero_velocity" (predict v_j = 0) or "reciprocal"
    (no prediction, half the barrier decrease); margin: m added to the robot's own radius
    in its CBF rows (the usual remedy; collisions are still judged on the true radii).
    """

    position_noise: float = 0.0
    velocity_noise: float = 0.0
    delay: int = 0
    drop: float = 0.0
    drop_fallback: str = "zero_velocity"
    margin: float = 0.0

    def __post_init__(self):
        for name in ("position_noise", "velocity_noise", "margin"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, int | float)
                                               and math.isfinite(value) and value >= 0):
                raise InputError.for_field(
                    name, f"must be a non-negative finite number, got {value!r}")
        check_int("delay", self.delay, 0)
        if isinstance(self.drop, bool) or not (isinstance(self.drop, int | float)
                                               and 0.0 <= self.drop <= 1.0):
            raise InputError.for_field("drop", f"must be a probability in [0, 1], got "
                                       f"{self.drop!r}")
        if self.drop_fallback not in DROP_FALLBACKS:
            raise InputError.for_field("drop_fallback", f"must be one of {DROP_FALLBACKS}, "
                                       f"got {self.drop_fallback!r}")

    @property
    def perfect(self) -> bool:
        """True for perfect, instant sensing (every level 0)."""
        return self == PerceptionConfig(drop_fallback=self.drop_fallback)


# Feature sizes: (rich, paper-exact).
AGENT_EDGE_FEATURES = (6, 4)
OBSTACLE_EDGE_FEATURES = (4, 2)
EGO_FEATURES = (5, 0)


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Architecture of the GNN policy. Hashable: static under jit.

    hidden: width of every MLP layer; layers: hidden layers per MLP (F_ma, F_mo, F_u);
    ego_features: the rich variant (True) or the paper-exact one (False, see the module
    docstring); max_agent_neighbours / max_obstacle_neighbours: None = all pairs, K = the K
    nearest neighbours of each agent (jcbf.model.graph); init_log_std: log of the std of the
    pre-squash Gaussian at initialisation.
    """

    hidden: int = 64
    layers: int = 2
    ego_features: bool = True
    max_agent_neighbours: int | None = None
    max_obstacle_neighbours: int | None = None
    init_log_std: float = -0.5
    # How messages are pooled over an agent's neighbours (AGGREGATIONS): "sum" (the
    # paper's), "mean" (over the real neighbours; density invariant) or "attention"
    # (softmax-weighted over the real neighbours; see jcbf.policies.gnn).
    aggregation: str = "sum"
    # Exploration (issue 24): False, one learned log-std per CBF parameter for every agent
    # (the default); True, plus a bounded per-agent offset computed from the actor's
    # features, so that the policy can explore more where it is unsure.
    state_dependent_std: bool = False
    # Tie-breaking (issue 24): each agent edge j -> i also carries prio_j - prio_i, the
    # priorities robots draw at reset (ControllerConfig.draw_priorities).
    priority_input: bool = False
    # The policy's outputs (POLICY_OUTPUTS), "gains" first: ("gains",) is the paper's
    # head; ("gains", "margin") adds a learned radius margin, bounded in [0, margin_max]
    # metres, that inflates the agent's radius in its own QP rows (metrics keep the true
    # radii): caution where sensing is poor or neighbours are close, boldness elsewhere.
    # ("gains", "target") lets the policy steer: the CLF row uses V = ||p_i - (d_i +
    # w_i)||^2 with |w_i| <= target_max metres; the CBF rows, the box, the reward and
    # every metric are unchanged (the goal stays d_i).
    outputs: tuple[str, ...] = ("gains",)
    margin_max: float = 0.1
    target_max: float = 0.5
    # A fixed order in the learned shares (issue 26): k >= 0 adds k (prio_i - prio_j) to
    # the pair's logit g(x_ij) - g(x_ji), so at a large k the lower-priority robot of a
    # pair yields from the start and g learns departures from that order. Needs the
    # "share" output and priority_input. 0: the shares' own logit alone.
    share_priority_gain: float = 0.0

    def __post_init__(self):
        outputs = self.outputs
        if isinstance(outputs, list):
            outputs = tuple(outputs)
            object.__setattr__(self, "outputs", outputs)
        if not isinstance(outputs, tuple) or not outputs or outputs[0] != "gains" \
                or len(set(outputs)) != len(outputs) \
                or any(name not in POLICY_OUTPUTS for name in outputs):
            raise InputError.for_field(
                "outputs", f"must be 'gains' followed by distinct names of "
                f"{POLICY_OUTPUTS[1:]}, got {self.outputs!r}")
        check_number("margin_max", self.margin_max, 0.0, inclusive=False)
        check_number("target_max", self.target_max, 0.0, inclusive=False)
        check_number("share_priority_gain", self.share_priority_gain, 0.0)
        if self.share_priority_gain > 0 and not ("share" in outputs
                                                 and self.priority_input is True):
            raise InputError.for_field(
                "share_priority_gain", "orders the learned shares by the robots' "
                "priorities: it needs the 'share' output and priority_input = True, got "
                f"outputs {outputs!r}, priority_input {self.priority_input!r}")
        if "share" in outputs and self.max_agent_neighbours is not None:
            raise InputError.for_field(
                "max_agent_neighbours", "must be None with the 'share' output: a pair's "
                "shares need both robots' edges to each other (all pairs within sigma), "
                f"got {self.max_agent_neighbours!r}")
        for name in ("state_dependent_std", "priority_input"):
            if not isinstance(getattr(self, name), bool):
                raise InputError.for_field(name, f"must be a bool, got "
                                           f"{getattr(self, name)!r}")
        if self.aggregation not in AGGREGATIONS:
            raise InputError.for_field(
                "aggregation", f"must be one of {AGGREGATIONS}, got {self.aggregation!r}")
        check_int("hidden", self.hidden, 1)
        check_int("layers", self.layers, 1)
        if not isinstance(self.ego_features, bool):
            raise InputError.for_field("ego_features",
                                       f"must be a bool, got {self.ego_features!r}")
        for name in ("max_agent_neighbours", "max_obstacle_neighbours"):
            value = getattr(self, name)
            if value is not None:
                check_int(name, value, 1)
        value = self.init_log_std
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise InputError.for_field("init_log_std",
                                       f"must be a finite number, got {value!r}")

    @property
    def feature_sizes(self) -> tuple[int, int, int]:
        """(agent-edge, obstacle-edge, ego) feature sizes of this variant."""
        v = 0 if self.ego_features else 1
        return (AGENT_EDGE_FEATURES[v] + int(self.priority_input), OBSTACLE_EDGE_FEATURES[v],
                EGO_FEATURES[v])


def refuse_second_cap(policy: PolicyConfig, prefix: str = "", rows: int | None = None
                      ) -> None:
    """Refuse a policy neighbour limit (max_agent_neighbours / max_obstacle_neighbours)
    on a capped QP, naming the field (``prefix`` + name): the tables are the policy's
    edges too, one cap for both. rows: the QP's agent rows, for the message."""
    capped = "capped" if rows is None else f"capped (controller.qp_agent_rows = {rows})"
    for name in ("max_agent_neighbours", "max_obstacle_neighbours"):
        value = getattr(policy, name)
        if value is not None:
            raise InputError.for_field(
                f"{prefix}{name}", f"must be None when the QP is {capped}: the tables are "
                f"the policy's edges too, one cap for both; got {value!r}")


def check_share_rows(controller: ControllerConfig, field: str = "outputs") -> None:
    """Learned shares replace the reciprocal model's 1/2 (jcbf.policies.shares): refuse a
    controller whose agent rows are not reciprocal, or are capped (a cap may keep j in
    i's rows and drop i from j's, and the pair's guarantee needs both rows)."""
    if controller.neighbour_model != "reciprocal":
        raise InputError.for_field(
            field, "'share' needs controller.neighbour_model 'reciprocal' (the shares "
            f"replace its 1/2), got {controller.neighbour_model!r}")
    if controller.qp_agent_rows is not None:
        raise InputError.for_field(
            field, "'share' needs every agent row (controller.qp_agent_rows None): both "
            f"robots of a pair must keep their rows, got {controller.qp_agent_rows!r}")


def check_single_cap(controller: ControllerConfig, policy: PolicyConfig) -> None:
    """One cap on an agent's neighbours, never two (:func:`refuse_second_cap` when the
    controller caps the QP)."""
    if controller.qp_agent_rows is not None:
        refuse_second_cap(policy, "policy.", controller.qp_agent_rows)


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters. Frozen and hashable: static under jit.

    The CPU defaults (1,024 environments x 8 steps = 8,192 environment-steps, 32,768
    agent-steps with 4 agents, per update; the team objective) train ``poc`` in minutes on
    2 cores. They won the ablation of README "Ablation" against 64 x 128 and against the
    individual objective. On a GPU use ``num_envs >= 4096``.
    """

    num_envs: int = 1024
    # Rollout length per update, per environment: with the truncation bootstrap and the
    # staggered episode clocks (jcbf.train.state.init_runner) it need not cover an episode.
    num_steps: int = 8
    epochs: int = 4
    minibatches: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    learning_rate: float = 3e-4
    max_grad_norm: float = 0.5
    # Rewards are multiplied by this for learning only (logged returns are raw): it keeps
    # value targets O(1), so the critic's gradients do not dominate the clipped global norm.
    reward_scale: float = 0.1
    # What is maximised (OBJECTIVES): "individual", each agent's own discounted return with
    # its own critic; "team", the paper's discounted team return r = sum_i r_i (eq.
    # expectedDiscounted) with a team critic, its advantage shared by every agent's action.
    objective: str = "team"
    # The time cap is a truncation, not a terminal state (DESIGN 1): the return of a
    # step at the cap is bootstrapped from the critic's value of the state it reached.
    # False cuts returns at the cap, as jcbf did before (kept for the ablation).
    bootstrap_truncation: bool = True
    # Training levers of issue 24 (README, Training); each default keeps the update as it
    # was, bit for bit.
    # The value loss clips the new value within clip_eps of the rollout's (True, the PPO
    # reference code's), or is a plain squared error (False).
    clip_value: bool = True
    # Critic targets normalised by running statistics of the returns (a debiased moving
    # average of their mean and second moment over updates, kept in the checkpoint): the
    # critic predicts standardised returns, de-standardised wherever a value is used.
    value_norm: bool = False
    # Separate gradient clips and learning rates of the critic (its trunk and heads) and
    # the actor; None: one global-norm clip (max_grad_norm) and one learning rate for both.
    critic_max_grad_norm: float | None = None
    critic_learning_rate: float | None = None
    # KL guard: an update's remaining minibatch steps are skipped once a minibatch's
    # approximate KL from the rollout's policy exceeds 1.5 x target_kl. None: no guard.
    target_kl: float | None = None
    # Learning rate decayed linearly to 0 over this many updates (then 0); None: constant.
    lr_decay_updates: int | None = None
    # Exploration noise held for this many steps: every agent's standard normal draw is
    # redrawn when its environment's step counter is a multiple of noise_hold (and at
    # reset), so a sampled deviation persists; 1 = white noise at the control rate.
    noise_hold: int = 1
    # Exploration annealed (issue 24): after every update the base log-std (the learned
    # state-independent one) is capped at a level falling linearly from
    # PolicyConfig.init_log_std to final_log_std over std_decay_updates updates, then held,
    # so that the sampled policy PPO improves converges to the mean action that is
    # deployed. A projection after the Adam steps: the next rollout's stored log-probs are
    # those of the capped policy, so the ratio stays exact. None: no cap.
    std_decay_updates: int | None = None
    final_log_std: float = -2.5
    # Phase warm-up (issue 24): the staggered clocks spread the time-outs, but every
    # environment still starts from its reset layout, so update k trains only on the first
    # T k steps of episodes (on narrow_passage, T = 8: the first agents reach the gap
    # around update 10, the last arrive at steps 300-370, update ~40). With warmup, a
    # fresh run first plays ceil(max_steps / num_steps) rollouts under the initial policy
    # and discards them, so training starts from episodes spread over all their phases.
    warmup: bool = False
    # Lock-step phases (issue 24): every environment's clock starts at 0, so all time out
    # (or are cut at TrainConfig.train_max_steps) together and update k trains on phase
    # ~T k of every episode. The default staggers the clocks (init_runner), which spreads
    # the time-outs. With train_max_steps this repeats the phase order of the base's first
    # episode every cut, to test whether that order made its update-15 peak (measured: it
    # does not bring the peak back; docs/stability, "Lock-step phases").
    sync_clocks: bool = False
    # Keep the selected checkpoint (issue 24), both off by default and both needing
    # TrainConfig.select_episodes (the search seeds choose the anchor, never the test
    # seeds). anchor_coef: a trust region around the best checkpoint so far, the loss
    # adds anchor_coef x KL(pi_best || pi) over the batch's agent-steps once a checkpoint
    # has finished a selection episode (0: none). rollback_margin: a checkpoint whose
    # selection episode success is more than this below the best's is kept as a
    # checkpoint, and training goes on from the best's network with a fresh optimiser
    # (None: never).
    anchor_coef: float = 0.0
    rollback_margin: float | None = None
    # Train under the sensing you deploy with (issue 27): perception levels
    # (PerceptionConfig), environment e of the batch sensing at level e % len(perception)
    # every update, so one batch can mix levels. () = perfect sensing (the paper's).
    # The actor (and the critic) read the agents' sensed view; dynamics, rewards and
    # collisions the true state.
    perception: tuple = ()

    def __post_init__(self):
        levels = self.perception
        if isinstance(levels, list | tuple):
            levels = tuple(PerceptionConfig(**level) if isinstance(level, dict) else level
                           for level in levels)
            object.__setattr__(self, "perception", levels)
        if not isinstance(levels, tuple) or not all(isinstance(level, PerceptionConfig)
                                                     for level in levels):
            raise InputError.for_field("perception", f"must be a tuple of PerceptionConfig "
                                       f"levels, got {self.perception!r}")
        for name in ("clip_value", "value_norm", "warmup", "sync_clocks"):
            if not isinstance(getattr(self, name), bool):
                raise InputError.for_field(name, f"must be a bool, got {getattr(self, name)!r}")
        for name in ("critic_max_grad_norm", "critic_learning_rate", "target_kl"):
            if getattr(self, name) is not None:
                _check_number(name, getattr(self, name), 0.0, inclusive=False)
        if self.lr_decay_updates is not None:
            check_int("lr_decay_updates", self.lr_decay_updates, 1)
        check_int("noise_hold", self.noise_hold, 1)
        _check_number("anchor_coef", self.anchor_coef, 0.0)
        if self.rollback_margin is not None and not (
                isinstance(self.rollback_margin, int | float)
                and not isinstance(self.rollback_margin, bool)
                and 0.0 <= self.rollback_margin <= 1.0):
            raise InputError.for_field("rollback_margin", f"must be in [0, 1] or None, "
                                       f"got {self.rollback_margin!r}")
        if self.std_decay_updates is not None:
            check_int("std_decay_updates", self.std_decay_updates, 1)
        if not (isinstance(self.final_log_std, int | float)
                and math.isfinite(self.final_log_std) and -10.0 <= self.final_log_std <= 2.0):
            raise InputError.for_field("final_log_std", f"must be a number in [-10, 2], "
                                       f"got {self.final_log_std!r}")
        if self.objective not in OBJECTIVES:
            raise InputError.for_field("objective",
                                       f"must be one of {OBJECTIVES}, got {self.objective!r}")
        if not isinstance(self.bootstrap_truncation, bool):
            raise InputError.for_field("bootstrap_truncation",
                                       f"must be a bool, got {self.bootstrap_truncation!r}")
        for name in ("num_envs", "num_steps", "epochs", "minibatches"):
            check_int(name, getattr(self, name), 1)
        if (self.num_envs * self.num_steps) % self.minibatches:
            raise InputError.for_field(
                "minibatches", f"({self.minibatches}) must divide num_envs * num_steps "
                f"({self.num_envs * self.num_steps})")
        for name, lo, hi in (("gamma", 0.0, 1.0), ("gae_lambda", 0.0, 1.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and lo <= value <= hi):
                raise InputError.for_field(name, f"must be in [{lo}, {hi}], got {value}")
        for name in ("clip_eps", "learning_rate", "max_grad_norm", "reward_scale"):
            _check_number(name, getattr(self, name), 0.0, inclusive=False)
        for name in ("vf_coef", "ent_coef"):
            _check_number(name, getattr(self, name), 0.0)


@dataclasses.dataclass(frozen=True)
class APGConfig:
    """Analytic policy gradients (jcbf.train.apg): the team return of windows of
    `horizon` steps differentiated through env.step and the QP, the tail bootstrapped by
    the team critic (short-horizon actor-critic). Frozen and hashable: static under jit.

    num_envs environments per update, each advancing `horizon` steps (auto-reset; the
    gradient stops at window boundaries and at resets); learning rates and the global-norm
    clip of the actor and of the critic; gamma, td_lambda: the critic's TD(lambda) target,
    computed as PPO's (jcbf.train.returns.compute_gae, truncation bootstrapped);
    critic_epochs x critic_minibatches Adam steps of the critic per update;
    reward_scale as PPO's.
    """

    num_envs: int = 256
    horizon: int = 32
    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    critic_learning_rate: float = 1e-3
    critic_max_grad_norm: float = 0.5
    gamma: float = 0.99
    td_lambda: float = 0.95
    critic_epochs: int = 4
    critic_minibatches: int = 4
    reward_scale: float = 0.1

    def __post_init__(self):
        for name in ("num_envs", "horizon", "critic_epochs", "critic_minibatches"):
            check_int(name, getattr(self, name), 1)
        if (self.num_envs * self.horizon) % self.critic_minibatches:
            raise InputError.for_field(
                "critic_minibatches", f"({self.critic_minibatches}) must divide num_envs * "
                f"horizon ({self.num_envs * self.horizon})")
        for name in ("gamma", "td_lambda"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise InputError.for_field(name, f"must be in [0, 1], got {value}")
        for name in ("learning_rate", "max_grad_norm", "critic_learning_rate",
                     "critic_max_grad_norm", "reward_scale"):
            _check_number(name, getattr(self, name), 0.0, inclusive=False)


# How the ES fitness measures the distance still to go (ESConfig.distance).
ES_DISTANCES = ("straight", "geodesic")


@dataclasses.dataclass(frozen=True)
class ESConfig:
    """Evolution strategies on the deployed controller (jcbf.train.es): antithetic
    Gaussian perturbations of the actor's mean head, each played with the *mean* action on
    the same fresh episodes, ranked by a fitness of what the experiments score (episode
    success, agents reaching, SPL, deep collisions), and an Adam step along the ranked
    perturbations (Salimans et al. 2017). Frozen and hashable: static under jit.

    population: perturbations per update (even: +delta and -delta pairs); episodes: the
    episodes every perturbation plays (common to all, with fresh layouts each update);
    sigma: the perturbations' std, in parameter units; learning_rate: Adam's;
    collision_weight: the fitness cost of an episode with a deep collision; horizon:
    steps per episode (None: the scenario's max_steps, resolved when training starts);
    distance: how the fitness measures the distance still to go, "straight" (the line to
    the goal) or "geodesic" (around the obstacles, :mod:`jcbf.rollout.geodesic`, on a
    geodesic_grid x geodesic_grid grid: a detour out of a trap scores as progress).
    """

    population: int = 16
    episodes: int = 8
    sigma: float = 0.002
    learning_rate: float = 1e-3
    collision_weight: float = 1.0
    horizon: int | None = None
    distance: str = "straight"
    geodesic_grid: int = 128

    def __post_init__(self):
        check_int("population", self.population, 2)
        if self.population % 2:
            raise InputError.for_field("population", f"must be even (antithetic pairs), "
                                       f"got {self.population}")
        check_int("episodes", self.episodes, 1)
        if self.horizon is not None:
            check_int("horizon", self.horizon, 1)
        for name in ("sigma", "learning_rate"):
            _check_number(name, getattr(self, name), 0.0, inclusive=False)
        _check_number("collision_weight", self.collision_weight, 0.0)
        if self.distance not in ES_DISTANCES:
            raise InputError.for_field("distance", f"must be one of {ES_DISTANCES}, "
                                       f"got {self.distance!r}")
        check_int("geodesic_grid", self.geodesic_grid, 8)


# The named checkpoints TrainConfig.init_step accepts besides a step number.
INIT_STEPS = ("best", "last")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A whole training run. Defaults: poc on this 2-core CPU in a few minutes."""

    scenario: str | None = "poc"
    scenario_file: str | None = None
    seed: int = 0
    updates: int = 150
    checkpoint_every: int = 10
    keep_checkpoints: int = 3
    eval_episodes: int = 20
    # Checkpoint selection (jcbf.runs.selection): every checkpoint's mean action plays this
    # many held-out seeds (1000..), and the run records its best and last checkpoints.
    # 0: no selection.
    select_episodes: int = 0
    # Curriculum (issue 24): training episodes are cut after this many steps (a
    # truncation, bootstrapped by the critic), so the updates keep training on the first
    # phase of the episodes; checkpoint selection and evaluation play the scenario's full
    # episodes. None: the scenario's max_steps.
    train_max_steps: int | None = None
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)
    # The paper's reward plus a collision penalty: without it PPO learns aggressive
    # parameters that shave the discrete-time safety margin (README, Training).
    controller: ControllerConfig = dataclasses.field(
        default_factory=lambda: ControllerConfig(collision_penalty=TRAIN_COLLISION_PENALTY))
    # "ppo" (the default) or "apg" (ALGOS); apg: its settings (unused by PPO).
    algo: str = "ppo"
    apg: APGConfig = dataclasses.field(default_factory=APGConfig)
    es: ESConfig = dataclasses.field(default_factory=ESConfig)
    # Fine-tuning (issue 24): start from the network (actor and critic) of another run's
    # checkpoint instead of a fresh one; the optimisers, the environments and the RNG
    # stream start fresh from `seed`. init_from: that run's folder (None: a fresh
    # network); init_step: its checkpoint, "best" (its best on the selection seeds),
    # "last" (its newest) or a step number. The two runs' PolicyConfig must be equal.
    init_from: str | None = None
    init_step: int | str = "best"

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise InputError.for_field("algo", f"must be one of {ALGOS}, got {self.algo!r}")
        if self.init_from is not None and not (isinstance(self.init_from, str)
                                               and self.init_from):
            raise InputError.for_field("init_from", "must be a run folder or None, got "
                                       f"{self.init_from!r}")
        if self.init_step not in INIT_STEPS:
            check_int("init_step", self.init_step, 1)
        check_seed("seed", self.seed)
        for name in ("updates", "checkpoint_every", "keep_checkpoints"):
            check_int(name, getattr(self, name), 1)
        check_int("eval_episodes", self.eval_episodes, 0)
        check_int("select_episodes", self.select_episodes, 0)
        if self.train_max_steps is not None:
            check_int("train_max_steps", self.train_max_steps, 1)
        check_single_cap(self.controller, self.policy)
        if self.ppo.perception and self.controller.qp_agent_rows is not None:
            raise InputError.for_field(
                "ppo.perception", "needs an uncapped QP (qp_agent_rows None): the capped "
                "tables read the true state")
        if "share" in self.policy.outputs:
            check_share_rows(self.controller, "policy.outputs")
            if self.algo not in ("apg", "es"):
                raise InputError.for_field(
                    "policy.outputs", "'share' is trained with algo 'apg' or 'es' only: the "
                    "shares are a deterministic function of the pair (both robots must "
                    "compute the same value), so PPO's likelihood ratio carries no gradient "
                    "to them; APG's gradient reaches them through the QP, and ES perturbs "
                    "them with the mean action it plays")
        if ((self.ppo.anchor_coef > 0 or self.ppo.rollback_margin is not None)
                and (self.algo != "ppo" or self.select_episodes == 0)):
            raise InputError.for_field(
                "ppo.anchor_coef" if self.ppo.anchor_coef > 0 else "ppo.rollback_margin",
                "keeps the best checkpoint on the selection seeds: it needs algo 'ppo' and "
                "select_episodes > 0")
        if self.policy.priority_input and not self.controller.draw_priorities:
            raise InputError.for_field(
                "policy.priority_input", "needs controller.draw_priorities = True (the "
                "robots must draw the priorities the policy reads)")

    @property
    def objective(self) -> str:
        """What the run maximises: ``ppo.objective`` (OBJECTIVES); APG and ES always the
        team's."""
        return "team" if self.algo in ("apg", "es") else self.ppo.objective

    @property
    def env_steps_per_update(self) -> int:
        """Environment-steps one update consumes (num_envs x steps of the algorithm; ES:
        population x episodes x its horizon, which must be resolved)."""
        if self.algo == "apg":
            return self.apg.num_envs * self.apg.horizon
        if self.algo == "es":
            if self.es.horizon is None:
                raise InputError.for_field("es.horizon", "is resolved from the scenario "
                                           "when training starts")
            return self.es.population * self.es.episodes * self.es.horizon
        return self.ppo.num_envs * self.ppo.num_steps

    @property
    def num_envs(self) -> int:
        if self.algo == "es":
            return self.es.population * self.es.episodes
        return self.apg.num_envs if self.algo == "apg" else self.ppo.num_envs


# PPOConfig fields added after runs were first saved, with the value that reproduces
# those runs (a config.json without them was written when they did not exist).
_PPO_FIELDS_ADDED = {"objective": "individual", "bootstrap_truncation": False}


def train_config_from_dict(data: dict) -> TrainConfig:
    """Inverse of ``to_jsonable`` for TrainConfig (as read back from config.json)."""
    data = dict(data)
    controller = dict(data.pop("controller"))
    controller["solver"] = SolverConfig(**controller["solver"])
    ppo = {**_PPO_FIELDS_ADDED, **data.pop("ppo")}
    apg = APGConfig(**data.pop("apg", {}))
    es = ESConfig(**data.pop("es", {}))
    return TrainConfig(ppo=PPOConfig(**ppo), apg=apg, es=es,
                       policy=PolicyConfig(**data.pop("policy")),
                       controller=ControllerConfig(**controller), **data)


def to_jsonable(obj: Any) -> Any:
    """A resolved config as plain JSON data (nested dataclasses become dicts)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    return obj


def dump_config(obj: Any) -> str:
    return json.dumps(to_jsonable(obj), indent=2, sort_keys=True)
