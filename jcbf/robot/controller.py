"""RobotController: what one real robot calls every control step.

::

    ctrl = RobotController.from_run("runs/poc")            # the trained GNN policy
    ctrl = RobotController.fixed((1.0, 1.0, 1.0, 1.0))     # or a fixed CBF
    cmd = ctrl.act({"position": [0, 2.5], "velocity": [0, 0], "goal": [0, -2.5],
                    "radius": 0.15, "neighbours": [...], "obstacles": [...]})
    cmd.u, cmd.cbf_params, cmd.status, cmd.delta, cmd.truncated

:meth:`RobotController.act` checks the observation (a plain dict with vectorised checks,
:func:`~jcbf.robot.observation.fast_arrays`; anything else, or a dict that fails them,
through :class:`~jcbf.robot.observation.Observation`, whose errors name the field), pads
it on the host into the controller's own reusable float32 buffer
(:func:`~jcbf.robot.padding.pad_arrays`), and makes one call of the compiled command of
:mod:`jcbf.robot.core`: one transfer in (the packed observation), one out (the packed
command). The command is compiled once per controller, ahead of time, on its first call.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.validate import check_int
from jcbf.config import CBF_PARAM_NAMES, ControllerConfig, PolicyConfig, check_share_rows
from jcbf.model import qp
from jcbf.policies import fixed_cbf_params, output_fields
from jcbf.robot import core
from jcbf.robot.observation import Observation, fast_arrays
from jcbf.robot.padding import Padding, observation_arrays, pad_arrays

# Default slots when neither the caller nor the policy says more (the paper's scenarios
# have at most 3 other robots and 8 obstacles; a slot costs one masked QP row and one GNN
# node of the local environment).
DEFAULT_MAX_NEIGHBOURS = 8
DEFAULT_MAX_OBSTACLES = 8


@dataclasses.dataclass(frozen=True, eq=False)
class Command:
    """One step's command.

    u [2] (m/s): the control to apply (zero when reached or when the QP is not solved);
    cbf_params [4]: (zeta_a, zeta_o, eta_a, eta_o) used; status: "reached" (within
    goal_tol of the goal: u = 0), else the solver's verdict, "solved", "infeasible" (the
    CBF rows and the box have no common point: u = 0, as the paper says) or
    "unconverged" (osqp only); solver_status: the int code of :mod:`jcbf.model.qp`
    exactly as the environment reports it (``info["status"]``: SOLVED = 0 when reached);
    delta: the CLF slack of the QP (0 unless moving); truncated: more neighbours or
    obstacles were sensed within sigma than the controller has slots, so the farthest
    were ignored (see :mod:`jcbf.robot.padding`); outputs: the policy's declared outputs
    beyond the gains, key -> value (e.g. ``radius_margins``: the margin in metres its QP
    added to the robot's radius); empty for the paper's head and fixed CBFs.
    """

    u: np.ndarray
    cbf_params: np.ndarray
    status: str
    solver_status: int
    delta: float
    truncated: bool
    outputs: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data (``outputs`` only when the policy declares any)."""
        data = {"u": self.u.tolist(),
                "cbf_params": dict(zip(CBF_PARAM_NAMES, self.cbf_params.tolist(),
                                       strict=True)),
                "status": self.status, "solver_status": self.solver_status,
                "delta": self.delta, "truncated": self.truncated}
        if self.outputs:
            data["outputs"] = dict(self.outputs)
        return data


def _capacity(field: str, value: int | None, *minimums: int | None) -> int:
    if value is None:
        return max(m for m in minimums if m is not None)
    return check_int(field, value, 1)


def _cbf_params(values) -> np.ndarray:
    """(zeta_a, zeta_o, eta_a, eta_o) from a sequence of 4 or a mapping by name,
    validated as every fixed CBF is (zeta > 0, eta >= 1), errors naming the component."""
    if isinstance(values, Mapping):
        unknown = sorted(set(values) - set(CBF_PARAM_NAMES))
        missing = [name for name in CBF_PARAM_NAMES if name not in values]
        if unknown or missing:
            raise InputError.for_field("cbf_params", f"must have the keys "
                                       f"{list(CBF_PARAM_NAMES)}, got {sorted(values)}")
        named = {name: values[name] for name in CBF_PARAM_NAMES}
    else:
        if isinstance(values, str) or not isinstance(values, Sequence | np.ndarray) \
                or len(values) != len(CBF_PARAM_NAMES):
            raise InputError.for_field("cbf_params", f"must be 4 numbers "
                                       f"{CBF_PARAM_NAMES}, got {values!r}")
        named = dict(zip(CBF_PARAM_NAMES, values, strict=True))
    # Every component is given, so the shared zeta/eta (placeholders) are never used.
    return fixed_cbf_params(1.0, 1.0, **named)


class RobotController:
    """One robot's online-CBF controller: the GNN policy's mean CBF parameters, then the
    CLF-CBF QP, exactly as the batched environment computes them for an agent.

    net_params: the GNN's parameters (:func:`jcbf.policies.init`, or a checkpoint's);
    policy_config: its architecture; controller_config: the model's constants, the
    neighbour model and the solver (as the policy was trained with: see
    :meth:`from_run`); max_neighbours, max_obstacles: slots for sensed robots and
    obstacles (default :data:`DEFAULT_MAX_NEIGHBOURS` / :data:`DEFAULT_MAX_OBSTACLES`,
    or the policy's ``max_agent_neighbours`` / ``max_obstacle_neighbours`` if larger).
    Use :meth:`fixed` for a fixed CBF.
    """

    # The outputs beyond the four gains that its policy declares
    # (jcbf.model.cbf_params.OutputField); the GNN and fixed CBFs declare none.
    output_fields: tuple = ()
    _output_shapes: tuple = ()  # (key, shape) of output_fields in the packed command

    def __init__(self, net_params, policy_config: PolicyConfig = PolicyConfig(),
                 controller_config: ControllerConfig = ControllerConfig(), *,
                 max_neighbours: int | None = None, max_obstacles: int | None = None):
        if not isinstance(policy_config, PolicyConfig):
            raise InputError.for_field("policy_config", f"must be a PolicyConfig, got "
                                       f"{type(policy_config).__name__}")
        if policy_config.priority_input:
            raise InputError.for_field(
                "policy_config", "reads neighbours' priorities (priority_input), which a "
                "robot's observation does not carry yet; train without --priorities to "
                "deploy")
        if "share" in policy_config.outputs and isinstance(controller_config,
                                                           ControllerConfig):
            check_share_rows(controller_config, "controller_config")
        self._setup(controller_config,
                    _capacity("max_neighbours", max_neighbours, DEFAULT_MAX_NEIGHBOURS,
                              policy_config.max_agent_neighbours),
                    _capacity("max_obstacles", max_obstacles, DEFAULT_MAX_OBSTACLES,
                              policy_config.max_obstacle_neighbours))
        self.policy_config = policy_config
        self.output_fields = output_fields(policy_config)
        # (key, shape) of the declared outputs in the packed command, once, not per act.
        self._output_shapes = core.robot_output_shapes(self.output_fields,
                                                       self.max_neighbours)
        self.net_params = jax.device_put(jax.device_get(net_params))
        self.fixed_cbf_params = None
        self.source: dict[str, Any] = {"policy": "online"}

    @classmethod
    def fixed(cls, cbf_params, controller_config: ControllerConfig = ControllerConfig(), *,
              max_neighbours: int | None = None, max_obstacles: int | None = None
              ) -> RobotController:
        """A fixed-CBF controller: cbf_params = (zeta_a, zeta_o, eta_a, eta_o), a sequence
        or a mapping by name (zeta > 0, eta >= 1)."""
        self = cls.__new__(cls)
        theta = _cbf_params(cbf_params)
        self._setup(controller_config,
                    _capacity("max_neighbours", max_neighbours, DEFAULT_MAX_NEIGHBOURS),
                    _capacity("max_obstacles", max_obstacles, DEFAULT_MAX_OBSTACLES))
        self.policy_config = None
        self.net_params = None
        self.fixed_cbf_params = theta
        self.source = {"policy": "fixed", "cbf_params": theta.tolist()}
        return self

    @classmethod
    def from_run(cls, run_dir: str | Path, step: int | str | None = None, *,
                 max_neighbours: int | None = None, max_obstacles: int | None = None
                 ) -> RobotController:
        """The trained GNN policy of a ``jcbf.train`` run folder (its newest checkpoint,
        or `step`: a number or ``"best"``, :mod:`jcbf.runs.selection`), with the run's
        controller config (constants, neighbour model, solver). Default slots also cover
        the training scenario's other robots and obstacles. InputError naming ``run_dir``
        (or ``step``) when it cannot be read."""
        # jcbf.train knows the checkpoint's layout (an orbax RunnerState); imported here
        # so that a controller built from parameters never loads orbax or optax.
        from jcbf.runs import load_policy, read_run_config, run_scenario

        run_dir = Path(run_dir)
        if not run_dir.is_dir():
            raise InputError.for_field("run_dir", f"'{run_dir}' is not a folder", sep=": ")
        try:
            config = read_run_config(run_dir)
            scenario = run_scenario(run_dir)
            net_params, policy_config, loaded = load_policy(run_dir, step)
        except InputError as err:
            if err.field == "step":
                raise
            raise InputError.for_field("run_dir", str(err), sep=": ") from None
        self = cls(net_params, policy_config, config.controller,
                   max_neighbours=_capacity("max_neighbours", max_neighbours,
                                            DEFAULT_MAX_NEIGHBOURS,
                                            policy_config.max_agent_neighbours,
                                            scenario.num_agents - 1),
                   max_obstacles=_capacity("max_obstacles", max_obstacles,
                                           DEFAULT_MAX_OBSTACLES,
                                           policy_config.max_obstacle_neighbours,
                                           scenario.num_obstacles))
        self.source = {"policy": "online", "run": str(run_dir), "step": int(loaded)}
        return self

    def _setup(self, controller_config: ControllerConfig, max_neighbours: int,
               max_obstacles: int) -> None:
        if not isinstance(controller_config, ControllerConfig):
            raise InputError.for_field("controller_config", f"must be a ControllerConfig, "
                                       f"got {type(controller_config).__name__}")
        self.controller_config = controller_config
        self.max_neighbours = max_neighbours
        self.max_obstacles = max_obstacles
        self.base_params = core.local_params(controller_config, max_neighbours,
                                             max_obstacles)
        # The packed input, reused call after call (a call waits for its result, so the
        # buffer is free again when the next observation is padded into it).
        self._buffer = np.zeros(core.input_size(max_neighbours, max_obstacles), np.float32)
        self._packed_call = None

    def _command_fn(self):
        """``(obs, base) -> RobotOutput`` of this controller (weights closed over)."""
        if self.net_params is None:
            theta = self.fixed_cbf_params
            return lambda obs, base: core.fixed_command(theta, obs, base)
        net_params, config = self.net_params, self.policy_config
        return lambda obs, base: core.online_command(net_params, obs, base, config)

    def packed_call(self):
        """The compiled ``flat [7 + 6K + 4M] float32 -> [9 + X] float32`` command (X: the
        policy's declared outputs; :func:`jcbf.robot.core.packed_command`), compiled
        ahead of time on first use."""
        if self._packed_call is None:
            # The weights and the model's constants are closed over (constants of the
            # program), so a call passes one array: nothing else to flatten or transfer.
            command_fn, base = self._command_fn(), self.base_params
            fn = jax.jit(lambda flat: core.packed_command(command_fn, flat, base))
            self._packed_call = fn.lower(self._buffer).compile()
        return self._packed_call

    def pad(self, observation: Observation | Mapping[str, Any],
            out: np.ndarray | None = None) -> Padding:
        """The checked observation in this controller's slots (host numpy), written into
        `out` (a float32 buffer of :func:`jcbf.robot.core.input_size`) or a new one."""
        arrays = fast_arrays(observation)
        if arrays is None:
            if isinstance(observation, Mapping):
                observation = Observation.from_dict(observation)
            elif not isinstance(observation, Observation):
                raise InputError.for_field("observation", f"must be an Observation or a "
                                           f"dict, got {type(observation).__name__}")
            arrays = observation_arrays(observation)
        return pad_arrays(*arrays, self.max_neighbours, self.max_obstacles,
                          self.controller_config.sigma, out)

    def act_padded(self, view: core.PaddedObservation) -> core.RobotOutput:
        """The jitted core on an already padded observation (device arrays out)."""
        if self.net_params is None:
            return core.jit_fixed_command(self.fixed_cbf_params, view, self.base_params)
        return core.jit_online_command(self.net_params, view, self.base_params,
                                       self.policy_config)

    def act(self, observation: Observation | Mapping[str, Any]) -> Command:
        """The command for one observation (an Observation, or a dict as parsed from
        JSON). A bad observation raises InputError naming the field. One device call,
        one transfer in and one out (module docstring)."""
        padding = self.pad(observation, self._buffer)
        out = core.unpack_output(self.packed_call()(padding.flat), self._output_shapes)
        code = out["status"]
        return Command(u=out["u"], cbf_params=out["cbf_params"],
                       status="reached" if out["reached"] else qp.STATUS_NAMES[code],
                       solver_status=code, delta=out["delta"],
                       truncated=padding.truncated, outputs=out["extras"])
