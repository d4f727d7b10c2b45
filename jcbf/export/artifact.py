"""Export a :class:`~jcbf.robot.RobotController` as a self-contained artifact folder.

::

    controller/
      controller.jax   jax.export serialisation of the per-robot command
      schema.json      inputs, outputs, units, status codes, sizes, padding rule, provenance
      loader.py        a copy of jcbf/export/loader.py (jax + numpy only)

The exported function is :func:`jcbf.robot.core.packed_command` of the controller's
command (:func:`jcbf.robot.core.online_command` or ``fixed_command``), the very function
:meth:`jcbf.robot.RobotController.act` calls: one float32 vector in, the 11 padded
observation arrays of :data:`INPUTS` laid out at the offsets the schema gives
(``inputs[i].offset``; masks as 1.0 / 0.0), and one float32 vector [9] out, ``(u,
cbf_params, status, delta, reached)`` of :data:`OUTPUTS` at their offsets. So a robot
makes one call with one transfer each way. The network weights, the fixed CBF
parameters and the model's constants are closed over, so they are baked into the
program as constants: the artifact has nothing else to load.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.files import atomic_write, write_json, write_text
from jcbf.config import CBF_PARAM_NAMES, to_jsonable
from jcbf.export import loader
from jcbf.model import qp
from jcbf.model.cbf_params import output_fields
from jcbf.robot import RANGE_SLACK, SAME_POSITION, RobotController, core
from jcbf.robot.padding import EMPTY_SLOT_DISTANCE

# Platforms jax.export can lower for (it lowers for one absent from this machine, too).
KNOWN_PLATFORMS = ("cpu", "cuda", "rocm", "tpu")
DEFAULT_PLATFORMS = ("cpu", "cuda")
LOADER_FILE = "loader.py"

# (name, shape with K = max_neighbours and M = max_obstacles, dtype, unit, meaning), in
# the exported function's argument order (the fields of jcbf.robot.PaddedObservation).
INPUTS = (
    ("position", ("2",), "float32", "m", "the robot's position"),
    ("velocity", ("2",), "float32", "m/s", "the robot's velocity (its last applied u)"),
    ("goal", ("2",), "float32", "m", "the robot's goal"),
    ("radius", (), "float32", "m", "the robot's radius (> 0)"),
    ("neighbour_positions", ("K", "2"), "float32", "m", "sensed robots' positions"),
    ("neighbour_velocities", ("K", "2"), "float32", "m/s",
     "sensed robots' velocities (their last applied controls)"),
    ("neighbour_radii", ("K",), "float32", "m", "sensed robots' radii (>= 0)"),
    ("neighbour_mask", ("K",), "bool", None, "true = occupied slot, false = empty"),
    ("obstacle_centres", ("M", "2"), "float32", "m", "sensed obstacles' centres"),
    ("obstacle_radii", ("M",), "float32", "m", "sensed obstacles' radii (>= 0)"),
    ("obstacle_mask", ("M",), "bool", None, "true = occupied slot, false = empty"),
)
OUTPUTS = (
    ("u", ("2",), "float32", "m/s",
     "the control to apply; 0 when reached or when the QP is not solved"),
    ("cbf_params", ("4",), "float32", None,
     "(zeta_a, zeta_o, eta_a, eta_o) used: the policy's mean, or the fixed ones"),
    ("status", (), "int32", None,
     "the QP's verdict (status_codes); solved (0) when reached, as the environment says"),
    ("delta", (), "float32", None, "the QP's CLF slack (0 unless moving)"),
    ("reached", (), "bool", None, "within goal_tol of the goal (then u = 0)"),
)

PADDING_RULE = (
    "Neighbours (obstacles) more than range_slack m beyond sigma are dropped: centre "
    "distance for neighbours, surface distance (centre distance - radius) for obstacles. "
    "When more remain than the K (M) slots, the nearest by that distance are kept, in the "
    "order given, and the command reports truncated = true. Empty slots have mask false, "
    "radius 0, velocity 0, and sit empty_slot_distance, 2 x that, ... m from the robot "
    "along +x (obstacle slots also empty_slot_distance m along +y). Occupied slots beyond "
    "sigma are allowed: the exact sigma rule is applied again inside the function.")
RADII_RULE = (
    "Radii in metres; a robot's CBF row to a neighbour uses the sum of both radii, an "
    "obstacle row the robot's radius plus the obstacle's; sigma is compared with the "
    "centre distance between robots and with the surface distance to an obstacle.")


def _shape(symbolic: Sequence[str], k: int, m: int) -> tuple[int, ...]:
    return tuple(k if d == "K" else m if d == "M" else int(d) for d in symbolic)


def parse_platforms(value: str | Sequence[str]) -> tuple[str, ...]:
    """'cpu,cuda' (or a sequence) as distinct known platform names, in the order given."""
    names = value.split(",") if isinstance(value, str) else list(value)
    out: list[str] = []
    for name in (str(n).strip().lower() for n in names):
        if name not in KNOWN_PLATFORMS:
            raise InputError.for_field("platforms", f"must be a comma-separated list of "
                                       f"{list(KNOWN_PLATFORMS)}, got {value!r}")
        if name not in out:
            out.append(name)
    if not out:
        raise InputError.for_field("platforms", "must name at least one platform")
    return tuple(out)


def command_function(controller: RobotController):
    """``fn(flat [7 + 6K + 4M] float32) -> [9] float32`` of `controller`
    (:func:`jcbf.robot.core.packed_command`), its weights and constants closed over
    (pure; jit or export it)."""
    base = controller.base_params
    if controller.net_params is None:
        theta = np.asarray(controller.fixed_cbf_params, np.float32)
        run = lambda obs, base: core.fixed_command(theta, obs, base)
    else:
        # Host copies, so that the weights become constants of the exported program.
        net, config = jax.device_get(controller.net_params), controller.policy_config
        run = lambda obs, base: core.online_command(net, obs, base, config)
    return lambda flat: core.packed_command(run, flat, base)


def _export(fn, platforms: tuple[str, ...], avals):
    return jax.export.export(jax.jit(fn), platforms=platforms)(*avals)


def export_function(fn, avals, platforms: tuple[str, ...]):
    """(Exported, {platform: why it failed}): `fn` lowered for every platform of
    `platforms` that lowers. Lowering for an accelerator absent from this machine
    usually works, but a custom call without a lowering there would not: that platform
    is left out and its error recorded rather than losing the others. InputError naming
    ``platforms`` when none lowers."""
    try:
        return _export(fn, platforms, avals), {}
    except Exception:  # find out which platform failed, below
        pass
    failed: dict[str, str] = {}
    for platform in platforms:
        try:
            _export(fn, (platform,), avals)
        except Exception as err:  # any lowering error: record it
            first = (str(err).splitlines() or [""])[0]
            failed[platform] = f"{type(err).__name__}: {first[:500]}"
    ok = tuple(p for p in platforms if p not in failed)
    if not ok:
        raise InputError.for_field("platforms", f"lowering failed for every platform: "
                                   f"{failed}")
    return _export(fn, ok, avals), failed


def schema_of(controller: RobotController, platforms: Sequence[str],
              failed: dict[str, str], exported) -> dict[str, Any]:
    """The schema.json content of an artifact of `controller` (see the module docstring)."""
    k, m = controller.max_neighbours, controller.max_obstacles
    declared = output_fields(controller)
    extra_keys = tuple(sorted(core.robot_output_shapes(declared, k)))
    shapes = dict(extra_keys)
    out_layout = core.output_layout(extra_keys)
    offsets = {name: offset for name, offset, _ in (*core.input_layout(k, m), *out_layout)}
    extra_rows = tuple((field.key, shapes[field.key], "float32", field.unit or None,
                        field.description)
                       for field in sorted(declared, key=lambda f: f.key))
    spec = lambda rows: [{"name": name, "shape": list(_shape(shape, k, m)), "dtype": dtype,
                          "offset": offsets[name], "unit": unit, "meaning": meaning}
                         for name, shape, dtype, unit, meaning in rows]
    config = controller.controller_config
    return {
        "format": loader.FORMAT, "format_version": loader.FORMAT_VERSION,
        "function": loader.FUNCTION_FILE, "loader": LOADER_FILE,
        "serialization": "jax.export.Exported.serialize (load with jax.export.deserialize)",
        "calling_convention_version": int(exported.calling_convention_version),
        "platforms": list(platforms), "platforms_failed": failed,
        "jcbf_version": importlib.metadata.version("jcbf"),
        "jax_version": jax.__version__,
        "source": dict(controller.source),
        "policy_config": (None if controller.policy_config is None
                          else to_jsonable(controller.policy_config)),
        "controller_config": to_jsonable(config),
        "max_neighbours": k, "max_obstacles": m,
        "sigma": float(config.sigma), "goal_tol": float(config.goal_tol),
        "u_max": float(config.u_max), "dt": float(config.dt),
        "same_position": SAME_POSITION,
        # One float32 vector each way; each field at its offset, row-major; bool fields
        # (masks, reached) as 1.0 / 0.0 and the int status exactly, in float32.
        "input": {"dtype": "float32", "size": core.input_size(k, m)},
        "output": {"dtype": "float32", "size": core.output_size(extra_keys)},
        "inputs": spec(INPUTS), "outputs": spec(OUTPUTS + extra_rows),
        "cbf_param_names": list(CBF_PARAM_NAMES),
        # The outputs beyond the gains its policy declares (jcbf.model.cbf_params).
        "policy_outputs": [field.describe() for field in output_fields(controller)],
        "status_codes": {str(code): name for code, name in enumerate(qp.STATUS_NAMES)},
        "padding": {"rule": PADDING_RULE, "range_slack": RANGE_SLACK,
                    "empty_slot_distance": EMPTY_SLOT_DISTANCE},
        "radii": RADII_RULE,
        "observation": {
            "format": "one JSON object per line, the schema of jcbf.robot.Observation",
            "example": {"position": [0.0, 2.5], "velocity": [0.0, 0.0],
                        "goal": [0.0, -2.5], "radius": 0.15,
                        "neighbours": [{"position": [0.4, 2.3], "velocity": [0.0, -0.3],
                                        "radius": 0.15}],
                        "obstacles": [{"centre": [0.0, 0.0], "radius": 0.5}]}},
        "command": {"keys": ["u", "cbf_params", "status", "solver_status", "delta",
                             "truncated"],
                    "status": "'reached', else status_codes[solver_status]"},
        "requires": ["jax", "numpy", "flatbuffers"],
    }


def export_controller(controller: RobotController, out_dir: str | Path,
                      platforms: str | Sequence[str] = DEFAULT_PLATFORMS) -> dict[str, Any]:
    """Write the artifact folder of `controller` in `out_dir` (created; its three files
    replaced) and return its schema. ``schema["platforms"]`` are those it was lowered
    for, ``schema["platforms_failed"]`` why the others (of `platforms`) were not."""
    if not isinstance(controller, RobotController):
        raise InputError.for_field("controller", f"must be a RobotController, got "
                                   f"{type(controller).__name__}")
    platforms = parse_platforms(platforms)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError.for_field("out", f"'{out_dir}' exists and is not a folder",
                                   sep=": ")
    k, m = controller.max_neighbours, controller.max_obstacles
    avals = [jax.ShapeDtypeStruct((core.input_size(k, m),), jnp.float32)]
    exported, failed = export_function(command_function(controller), avals, platforms)
    schema = schema_of(controller, exported.platforms, failed, exported)
    blob = bytes(exported.serialize())
    atomic_write(out_dir / loader.FUNCTION_FILE, lambda fh: fh.write(blob),
                 "exported controller")
    write_text(out_dir / LOADER_FILE,
               Path(loader.__file__).read_text(encoding="utf-8"), "loader")
    # The schema last: a folder with a schema.json is complete.
    write_json(out_dir / loader.SCHEMA_FILE, schema, "controller schema", sort_keys=False)
    return schema
