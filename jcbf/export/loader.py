"""Run an exported jcbf controller with jax, numpy and the standard library alone.

An artifact folder (written by ``python -m jcbf.export``) holds ``controller.jax`` (a
``jax.export`` serialisation of one robot's command: GNN policy or fixed CBF, then the
CLF-CBF QP, weights baked in), ``schema.json`` (what it takes and returns) and a copy of
this file. Nothing here imports jcbf, flax, optax or orbax, so the folder runs on a robot
that has only ``jax`` (and the ``flatbuffers`` package ``jax.export`` reads with)::

    import sys; sys.path.insert(0, "controller")
    import loader
    ctrl = loader.load("controller")
    cmd = ctrl.act({"position": [0, 2.5], "velocity": [0, 0], "goal": [0, -2.5],
                    "radius": 0.15,
                    "neighbours": [{"position": [0.4, 2.3], "velocity": [0, -0.3],
                                    "radius": 0.15}],
                    "obstacles": [{"centre": [0, 0], "radius": 0.5}]})
    cmd["u"], cmd["cbf_params"], cmd["status"], cmd["delta"], cmd["truncated"]

or as a server of JSON lines, one observation in, one command out::

    python controller/loader.py [FOLDER] < observations.jsonl

The server answers every line, in order: a command, or ``{"error": ..., "field": ...}``
for a line that is not JSON, is longer than ``MAX_LINE_BYTES``, or is not a valid
observation (NaN, Inf, a missing or unknown field, ...); it never stops on a line. At
the end of input (or when the client closes its end) it exits 0 after one line on
stderr with its sustained rate (lines per second).

The observation is the JSON of ``jcbf.robot.Observation.from_dict`` and is checked the
same way (errors name the field, ``neighbours[2].position``); it is padded into the
artifact's K neighbour and M obstacle slots by the rule of ``jcbf/robot/padding.py``
(items more than ``range_slack`` m beyond sigma dropped, the nearest kept when more
remain than slots, ``truncated`` reported), whose constants come from ``schema.json``.
``tests/test_export.py`` checks both against jcbf's own, and the commands against
``RobotController.act``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import jax
import numpy as np

SCHEMA_FILE = "schema.json"
FUNCTION_FILE = "controller.jax"
FORMAT = "jcbf-exported-controller"
FORMAT_VERSION = 2  # 2: one packed float32 vector in and out

_FLOAT32_MAX = float(np.finfo(np.float32).max)
_TOP_KEYS = ("position", "velocity", "goal", "radius", "neighbours", "obstacles")
_REQUIRED_TOP = ("position", "velocity", "goal", "radius")
_NEIGHBOUR_KEYS = ("position", "velocity", "radius")
_OBSTACLE_KEYS = ("centre", "radius")


class InputError(ValueError):
    """A bad observation or artifact; ``str(err) == f"{field}{sep}{detail}"``, as
    ``jcbf.common.errors.InputError`` (redefined here so that this file needs no jcbf)."""

    def __init__(self, field: str, detail: str, sep: str = " "):
        super().__init__(f"{field}{sep}{detail}")
        self.field, self.detail, self.sep = field, detail, sep


# -- checking an observation (the rules of jcbf/robot/observation.py) ----------------------


def _vector(field: str, value: Any) -> np.ndarray:
    """[2] float64, finite and within float32's range."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(field, f"must be 2 finite numbers, got {value!r}") from None
    if arr.shape != (2,) or isinstance(value, str | bytes):
        raise InputError(field, f"must be 2 finite numbers [x, y], got {value!r}")
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > _FLOAT32_MAX):
        raise InputError(field, f"must be 2 finite numbers, got {arr.tolist()}")
    return arr


def _radius(field: str, value: Any, *, positive: bool) -> float:
    """A finite radius >= 0 (> 0 when `positive`), within float32's range."""
    bound = "> 0" if positive else ">= 0"
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(field, f"must be a finite number {bound}, got {value!r}")
    number = float(value)
    if not (math.isfinite(number) and number <= _FLOAT32_MAX
            and (number > 0 if positive else number >= 0)):
        raise InputError(field, f"must be a finite number {bound}, got {value!r}")
    return number


def _check_keys(field: str, what: str, data: Any, keys: Sequence[str],
                required: Sequence[str]) -> None:
    if not isinstance(data, Mapping):
        raise InputError(field or "observation", f"must be an object with keys {list(keys)}, "
                         f"got {type(data).__name__}")
    for key in data:
        if key not in keys:
            raise InputError(f"{field}.{key}" if field else str(key),
                             f"is not a key of {what} (expected one of {list(keys)})")
    for key in required:
        if key not in data:
            raise InputError(f"{field}.{key}" if field else key, "is missing")


def _items(field: str, value: Any) -> list:
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence):
        raise InputError(field, f"must be a list, got {type(value).__name__}")
    return list(value)


def check_observation(data: Any, same_position: float) -> dict[str, np.ndarray]:
    """A plain-dict observation checked, as float64 arrays: position, velocity, goal [2];
    radius []; neighbour_positions, neighbour_velocities [n, 2]; neighbour_radii [n];
    obstacle_centres [m, 2]; obstacle_radii [m] (m, m/s). A neighbour closer than
    `same_position` m to the robot is refused (its CBF row would have no normal)."""
    _check_keys("", "an observation", data, _TOP_KEYS, _REQUIRED_TOP)
    out = {name: _vector(name, data[name]) for name in ("position", "velocity", "goal")}
    out["radius"] = np.float64(_radius("radius", data["radius"], positive=True))
    rows: dict[str, list] = {"neighbour_positions": [], "neighbour_velocities": [],
                             "neighbour_radii": [], "obstacle_centres": [],
                             "obstacle_radii": []}
    for k, item in enumerate(_items("neighbours", data.get("neighbours", ()))):
        field = f"neighbours[{k}]"
        _check_keys(field, "a neighbour", item, _NEIGHBOUR_KEYS, _NEIGHBOUR_KEYS)
        p = _vector(f"{field}.position", item["position"])
        if float(np.hypot(*(p - out["position"]))) < same_position:
            raise InputError(f"{field}.position", f"{p.tolist()} is the robot's own position")
        rows["neighbour_positions"].append(p)
        rows["neighbour_velocities"].append(_vector(f"{field}.velocity", item["velocity"]))
        rows["neighbour_radii"].append(_radius(f"{field}.radius", item["radius"],
                                               positive=False))
    for k, item in enumerate(_items("obstacles", data.get("obstacles", ()))):
        field = f"obstacles[{k}]"
        _check_keys(field, "an obstacle", item, _OBSTACLE_KEYS, _OBSTACLE_KEYS)
        rows["obstacle_centres"].append(_vector(f"{field}.centre", item["centre"]))
        rows["obstacle_radii"].append(_radius(f"{field}.radius", item["radius"],
                                              positive=False))
    for name, values in rows.items():
        shape = (0,) if name.endswith("radii") else (0, 2)
        out[name] = np.array(values, np.float64).reshape(-1, *shape[1:]) if values \
            else np.zeros(shape)
    return out


_NUMBER_TYPES = (int, float)


def _finite_float32(values: np.ndarray) -> bool:
    return bool(np.isfinite(values).all() and (np.abs(values) <= _FLOAT32_MAX).all())


def fast_check(data: Any, same_position: float) -> dict[str, np.ndarray] | None:
    """:func:`check_observation`'s arrays of a plainly valid dict, from a few vectorised
    tests (the rule of ``jcbf.robot.observation.fast_arrays``); None when any test fails
    or the form is unusual, and the caller then runs :func:`check_observation`, whose
    per-field checks name the field at fault. It accepts only what that accepts, with
    the same values (``tests/test_export.py`` checks both)."""
    if type(data) is not dict or not data.keys() <= set(_TOP_KEYS) \
            or not all(key in data for key in _REQUIRED_TOP):
        return None
    radius = data["radius"]
    neighbours, obstacles = data.get("neighbours", []), data.get("obstacles", [])
    if type(radius) not in _NUMBER_TYPES or type(neighbours) is not list \
            or type(obstacles) is not list:
        return None
    keys_n, keys_o = set(_NEIGHBOUR_KEYS), set(_OBSTACLE_KEYS)
    if not all(type(item) is dict and item.keys() == keys_n for item in neighbours) \
            or not all(type(item) is dict and item.keys() == keys_o for item in obstacles):
        return None
    n_rad = [item["radius"] for item in neighbours]
    o_rad = [item["radius"] for item in obstacles]
    if not all(type(r) in _NUMBER_TYPES for r in n_rad + o_rad):
        return None
    try:
        own = np.array([data["position"], data["velocity"], data["goal"]], np.float64)
        n_vec = np.array([[item["position"], item["velocity"]] for item in neighbours],
                         np.float64).reshape(len(neighbours), 2, 2)
        o_pos = np.array([item["centre"] for item in obstacles],
                         np.float64).reshape(len(obstacles), 2)
    except (TypeError, ValueError):
        return None
    radii = np.array([radius, *n_rad, *o_rad], np.float64)
    if own.shape != (3, 2) or not (_finite_float32(own) and _finite_float32(n_vec)
                                   and _finite_float32(o_pos) and _finite_float32(radii)
                                   and radii[0] > 0 and (radii[1:] >= 0).all()):
        return None
    n_pos = n_vec[:, 0]
    if len(neighbours) and np.hypot(*(n_pos - own[0]).T).min() < same_position:
        return None
    k = len(neighbours)
    return {"position": own[0], "velocity": own[1], "goal": own[2],
            "radius": np.float64(radius), "neighbour_positions": n_pos,
            "neighbour_velocities": n_vec[:, 1], "neighbour_radii": radii[1:1 + k],
            "obstacle_centres": o_pos, "obstacle_radii": radii[1 + k:]}


# -- padding (the rule of jcbf/robot/padding.py) -------------------------------------------


def _keep(distance: np.ndarray, reach: float, capacity: int) -> tuple[np.ndarray, int]:
    """Indices of the (at most `capacity`) nearest items within `reach`, in their given
    order, and how many within reach found no slot."""
    in_range = np.flatnonzero(distance <= reach)
    if in_range.size <= capacity:
        return in_range, 0
    nearest = in_range[np.argsort(distance[in_range], kind="stable")[:capacity]]
    return np.sort(nearest), int(in_range.size - capacity)


def pad(obs: Mapping[str, np.ndarray], max_neighbours: int, max_obstacles: int,
        sigma: float, range_slack: float, empty_slot_distance: float
        ) -> tuple[dict[str, np.ndarray], bool]:
    """(the exported function's inputs by name, truncated) for a checked observation.

    Neighbours are ranked by centre distance, obstacles by surface distance (centre
    distance - radius); empty slots are masked and placed `empty_slot_distance`,
    2 x that, ... m from the robot along +x (obstacles also that far along +y)."""
    p = obs["position"]
    kept_n, dropped_n = _keep(np.linalg.norm(obs["neighbour_positions"] - p, axis=1),
                              sigma + range_slack, max_neighbours)
    surface = np.linalg.norm(obs["obstacle_centres"] - p, axis=1) - obs["obstacle_radii"]
    kept_o, dropped_o = _keep(surface, sigma + range_slack, max_obstacles)

    def slots(count: int, offset_y: float) -> np.ndarray:
        along = empty_slot_distance * (1.0 + np.arange(count))
        return p[None, :] + along[:, None] * np.array([1.0, 0.0]) + np.array([0.0, offset_y])

    k, ko = kept_n.size, kept_o.size
    positions = slots(max_neighbours, 0.0)
    positions[:k] = obs["neighbour_positions"][kept_n]
    velocities = np.zeros((max_neighbours, 2))
    velocities[:k] = obs["neighbour_velocities"][kept_n]
    radii = np.zeros(max_neighbours)
    radii[:k] = obs["neighbour_radii"][kept_n]
    centres = slots(max_obstacles, empty_slot_distance)
    centres[:ko] = obs["obstacle_centres"][kept_o]
    o_radii = np.zeros(max_obstacles)
    o_radii[:ko] = obs["obstacle_radii"][kept_o]

    f32 = lambda x: np.asarray(x, np.float32)
    inputs = {"position": f32(p), "velocity": f32(obs["velocity"]), "goal": f32(obs["goal"]),
              "radius": f32(obs["radius"]), "neighbour_positions": f32(positions),
              "neighbour_velocities": f32(velocities), "neighbour_radii": f32(radii),
              "neighbour_mask": np.arange(max_neighbours) < k,
              "obstacle_centres": f32(centres), "obstacle_radii": f32(o_radii),
              "obstacle_mask": np.arange(max_obstacles) < ko}
    return inputs, bool(dropped_n or dropped_o)


# -- the artifact --------------------------------------------------------------------------


class ExportedController:
    """An artifact folder, deserialised. ``schema``: its schema.json; ``max_neighbours``
    (K), ``max_obstacles`` (M), ``sigma`` (m): its sizes; :meth:`act` the command."""

    def __init__(self, folder: str | Path):
        folder = Path(folder)
        where = lambda detail: InputError("controller", f"'{folder}' {detail}", sep=": ")
        if not folder.is_dir():
            raise where("is not a folder")
        try:
            schema = json.loads((folder / SCHEMA_FILE).read_text(encoding="utf-8"))
            blob = (folder / FUNCTION_FILE).read_bytes()
        except FileNotFoundError as err:
            raise where(f"is not an exported controller: no {Path(err.filename).name}") \
                from None
        except (OSError, ValueError) as err:
            raise where(f"cannot be read: {err}") from None
        if not isinstance(schema, dict) or schema.get("format") != FORMAT:
            raise where(f"{SCHEMA_FILE} is not a {FORMAT} schema")
        if schema.get("format_version") != FORMAT_VERSION:
            raise where(f"{SCHEMA_FILE} has format_version {schema.get('format_version')!r}; "
                        f"this loader reads {FORMAT_VERSION}")
        try:
            exported = jax.export.deserialize(bytearray(blob))
        except Exception as err:  # any decoding failure means a bad file
            raise where(f"has an unreadable {FUNCTION_FILE}: {type(err).__name__}: "
                        f"{err}") from None
        self.folder = folder
        self.schema = schema
        self.exported = exported
        try:
            self.max_neighbours = int(schema["max_neighbours"])
            self.max_obstacles = int(schema["max_obstacles"])
            self.sigma = float(schema["sigma"])
            self._inputs = [(spec["name"], tuple(spec["shape"]), np.dtype(spec["dtype"]),
                             int(spec["offset"])) for spec in schema["inputs"]]
            self._outputs = [(spec["name"], tuple(spec["shape"]), np.dtype(spec["dtype"]),
                              int(spec["offset"])) for spec in schema["outputs"]]
            # The packed input, reused call after call (each call waits for its result),
            # and a view of it per input, made once.
            self._buffer = np.zeros(int(schema["input"]["size"]), np.float32)
            self._views = {name: self._buffer[offset:offset + int(np.prod(shape, dtype=int))]
                           .reshape(shape) for name, shape, _, offset in self._inputs}
            rule = schema["padding"]
            self._reach = self.sigma + float(rule["range_slack"])
            empty = float(rule["empty_slot_distance"])
            along = lambda count: empty * (1.0 + np.arange(count))
            self._empty_n = np.stack([along(self.max_neighbours),
                                      np.zeros(self.max_neighbours)], -1)
            self._empty_o = np.stack([along(self.max_obstacles),
                                      np.full(self.max_obstacles, empty)], -1)
        except (KeyError, TypeError, ValueError) as err:
            raise where(f"has a malformed {SCHEMA_FILE}: {type(err).__name__}: {err}") \
                from None
        # One compile per process, on the first call (Exported.call alone re-traces).
        self._call = jax.jit(exported.call)

    def pack(self, inputs: Mapping[str, Any]) -> np.ndarray:
        """The packed float32 input of padded inputs by name (shapes and dtypes of
        ``schema["inputs"]``; checked, errors naming the input), in the reusable buffer."""
        for name, shape, dtype, offset in self._inputs:
            if name not in inputs:
                raise InputError(name, "is missing")
            arr = np.asarray(inputs[name])
            if arr.shape != shape:
                raise InputError(name, f"must have shape {list(shape)}, got {list(arr.shape)}")
            if dtype.kind == "f" and not np.all(np.isfinite(arr)):
                raise InputError(name, "must be finite")
            size = int(np.prod(shape, dtype=int))
            self._buffer[offset:offset + size] = arr.reshape(-1)
        return self._buffer

    def unpack(self, flat: Any) -> dict[str, np.ndarray]:
        """The outputs by name (u [2], cbf_params [4], status [], delta [], reached []) of
        a packed output."""
        flat = np.asarray(flat)
        out = {}
        for name, shape, dtype, offset in self._outputs:
            size = int(np.prod(shape, dtype=int))
            value = flat[offset:offset + size].reshape(shape)
            out[name] = (value > 0.5) if dtype.kind == "b" else value.astype(dtype)
        return out

    def pad(self, observation: Any) -> tuple[dict[str, np.ndarray], bool]:
        """(the padded inputs by name, truncated) of a plain-dict observation; InputError
        naming the field when it is bad."""
        same = float(self.schema["same_position"])
        obs = fast_check(observation, same)
        if obs is None:
            obs = check_observation(observation, same)
        rule = self.schema["padding"]
        return pad(obs, self.max_neighbours, self.max_obstacles, self.sigma,
                   float(rule["range_slack"]), float(rule["empty_slot_distance"]))

    def act_padded(self, inputs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """The raw outputs (u [2], cbf_params [4], status [], delta [], reached []) of
        padded inputs by name (shapes and dtypes of ``schema["inputs"]``; checked, errors
        naming the input)."""
        return self.unpack(self._call(self.pack(inputs)))

    def _pad_into_buffer(self, observation: Any) -> bool:
        """The checked observation padded straight into the reusable buffer, by the rule
        of :func:`pad` (same values); returns truncated."""
        same = float(self.schema["same_position"])
        obs = fast_check(observation, same)
        if obs is None:
            obs = check_observation(observation, same)
        p, view = obs["position"], self._views
        k_slots, m_slots = self.max_neighbours, self.max_obstacles
        kept_n, dropped_n = _keep(np.linalg.norm(obs["neighbour_positions"] - p, axis=1),
                                  self._reach, k_slots)
        surface = np.linalg.norm(obs["obstacle_centres"] - p, axis=1) - obs["obstacle_radii"]
        kept_o, dropped_o = _keep(surface, self._reach, m_slots)
        k, ko = kept_n.size, kept_o.size
        view["position"][:] = p
        view["velocity"][:] = obs["velocity"]
        view["goal"][:] = obs["goal"]
        view["radius"][...] = obs["radius"]
        positions = p + self._empty_n
        positions[:k] = obs["neighbour_positions"][kept_n]
        view["neighbour_positions"][:] = positions
        for name, source, kept, count in (
                ("neighbour_velocities", "neighbour_velocities", kept_n, k),
                ("neighbour_radii", "neighbour_radii", kept_n, k),
                ("obstacle_radii", "obstacle_radii", kept_o, ko)):
            view[name][...] = 0.0
            view[name][:count] = obs[source][kept]
        centres = p + self._empty_o
        centres[:ko] = obs["obstacle_centres"][kept_o]
        view["obstacle_centres"][:] = centres
        view["neighbour_mask"][...] = 0.0
        view["neighbour_mask"][:k] = 1.0
        view["obstacle_mask"][...] = 0.0
        view["obstacle_mask"][:ko] = 1.0
        return bool(dropped_n or dropped_o)

    def act(self, observation: Any) -> dict[str, Any]:
        """The command for a plain-dict observation, as ``jcbf.robot.Command.to_dict``:
        u [2] (m/s), cbf_params {zeta_a, zeta_o, eta_a, eta_o}, status ("reached" or the
        solver's verdict), solver_status (int code), delta, truncated. One call of the
        exported function: the observation padded into one buffer, one vector back."""
        truncated = self._pad_into_buffer(observation)
        out = self.unpack(self._call(self._buffer))
        code = int(out["status"])
        status = "reached" if bool(out["reached"]) else self.schema["status_codes"][str(code)]
        command = {"u": out["u"].tolist(),
                   "cbf_params": dict(zip(self.schema["cbf_param_names"],
                                          out["cbf_params"].tolist(), strict=True)),
                   "status": status, "solver_status": code, "delta": float(out["delta"]),
                   "truncated": truncated}
        # The policy's declared outputs beyond the gains (e.g. radius_margins, m).
        declared = [field["key"] for field in self.schema.get("policy_outputs", [])]
        if declared:
            command["outputs"] = {key: (float(out[key]) if np.ndim(out[key]) == 0
                                        else out[key].tolist()) for key in sorted(declared)}
        return command


def load(folder: str | Path) -> ExportedController:
    """The artifact in `folder`; InputError naming ``controller`` if it is not one."""
    return ExportedController(folder)


# -- JSON lines ----------------------------------------------------------------------------


# A line longer than this (bytes) is answered with an error and skipped, never parsed:
# an observation with hundreds of neighbours is ~100 kB, so 1 MiB is far beyond any real
# one, and a bounded read keeps a runaway client from exhausting the robot's memory.
MAX_LINE_BYTES = 1 << 20


class _Oversized:
    """A line that exceeded MAX_LINE_BYTES (its length in bytes, at least)."""

    def __init__(self, length: int):
        self.length = length


def bounded_lines(stream: IO[bytes], limit: int = MAX_LINE_BYTES) -> Iterable:
    """The lines of a binary stream, each at most `limit` bytes; a longer line is read
    to its end in chunks (never held whole) and yielded as an :class:`_Oversized`. The
    last line may lack its newline (a client that closed mid-line)."""
    while True:
        line = stream.readline(limit + 1)
        if not line:
            return
        if len(line) <= limit or line.endswith(b"\n"):
            yield line
            continue
        length = len(line)
        while line and not line.endswith(b"\n"):
            line = stream.readline(limit)
            length += len(line)
        yield _Oversized(length)


def _answer(act: Callable[[Any], Mapping[str, Any]], line: Any,
            errors: tuple[type[BaseException], ...]) -> tuple[Mapping[str, Any], bool]:
    """(the reply to one line, whether it is a command)."""
    if isinstance(line, _Oversized):
        return {"error": f"observation is longer than {MAX_LINE_BYTES} bytes "
                f"({line.length}); it was skipped", "field": "observation"}, False
    try:
        data = json.loads(line)
    except (ValueError, RecursionError) as err:  # not JSON, not UTF-8, nested too deep
        return {"error": f"observation is not valid JSON ({str(err)[:200]})",
                "field": "observation"}, False
    try:
        return act(data), True
    except errors as err:
        return {"error": str(err), "field": getattr(err, "field", None)}, False
    except Exception as err:  # a robot's server must not die on one line: report it
        return {"error": f"internal error: {type(err).__name__}: {str(err)[:200]}",
                "field": None}, False


def _silence(out: IO[str]) -> None:
    """Point a closed pipe's file descriptor at /dev/null, so that the interpreter's
    final flush of `out` does not print an 'Exception ignored' traceback."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, out.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # not a real file: nothing to flush
        pass


def serve(act: Callable[[Any], Mapping[str, Any]], lines: Iterable[bytes | str],
          out: IO[str], errors: tuple[type[BaseException], ...] = (InputError,),
          report: IO[str] | None = None) -> dict[str, float]:
    """For each line of `lines` (e.g. :func:`bounded_lines`), one JSON line on `out`
    (flushed): ``act(observation)``, or ``{"error": message, "field": name}`` when the
    line is too long, not JSON, or `act` raises (one of `errors`: a bad observation;
    anything else is reported as an internal error and the loop goes on). Every line
    gets exactly one answer, so a client can pair them; the loop ends at the end of
    `lines` or when `out` is closed (a broken pipe). Returns, and writes one line on
    `report` if given, the sustained rate: lines, commands, errors, seconds and
    lines per second, from the first line read to the last answer written."""
    served = commands = 0
    start = None
    try:
        for line in lines:
            if start is None:
                start = time.perf_counter()
            reply, ok = _answer(act, line, errors)
            out.write(json.dumps(reply) + "\n")
            out.flush()
            served += 1
            commands += ok
    except BrokenPipeError:  # the client went away: stop serving, quietly
        _silence(out)
    seconds = 0.0 if start is None else time.perf_counter() - start
    stats = {"lines": served, "commands": commands, "errors": served - commands,
             "seconds": seconds, "lines_per_second": served / seconds if seconds else 0.0}
    if report is not None:
        report.write(f"served {served} lines ({commands} commands, {served - commands} "
                     f"errors) in {seconds:.3f} s: {stats['lines_per_second']:.0f} lines/s\n")
        report.flush()
    return stats


def main(argv: Sequence[str] | None = None) -> int:
    """``python loader.py [FOLDER]``: serve JSON lines on stdin/stdout with the artifact in
    FOLDER (default: the folder of this file). Exit 2 with one line on stderr when it
    cannot be loaded, 0 at the end of stdin."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) > 1 or any(a.startswith("-") for a in argv):
        print("usage: python loader.py [FOLDER] < observations.jsonl", file=sys.stderr)
        return 2
    try:
        controller = load(argv[0] if argv else Path(__file__).resolve().parent)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    serve(controller.act, bounded_lines(sys.stdin.buffer), sys.stdout, report=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
