"""Tests of jcbf.export and ``python -m jcbf.robot serve``: the exported artifact computes
what the in-process RobotController computes, its loader runs with jax alone (checked in a
subprocess), its padding and checks are jcbf.robot's, and the command lines write the
artifact, serve JSON lines and refuse bad input with one line and exit status 2.

Two artifacts are exported once per module, with 3 neighbour and 2 obstacle slots (so
that random observations of up to 5 robots and 4 obstacles truncate sometimes): a GNN
read from a run folder (an untrained runner with perturbed weights, checkpointed as
jcbf.train does, as in tests/test_robot.py: no PPO update is compiled) and a fixed CBF.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import make_scenario, write_untrained_run

from jcbf.cli import export as export_cli
from jcbf.cli import robot as robot_cli
from jcbf.common.errors import InputError
from jcbf.config import PolicyConfig
from jcbf.export import artifact, loader
from jcbf.robot import Observation, RobotController, pad_observation

K, M = 3, 2
THETA = (2.0, 0.7, 1.3, 1.8)
POLICY = PolicyConfig(hidden=16)
TINY = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]], [[0.0, 0.0]],
                     max_steps=5, name="tiny")
TOL = dict(rtol=1e-6, atol=1e-6)
SUBPROCESS_ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run folder as jcbf.train writes it, with one checkpoint at step 2 of an untrained
    runner whose weights are perturbed (at initialisation the actor head is ~0 and the
    GNN's output hardly depends on its input)."""
    path = tmp_path_factory.mktemp("run")
    write_untrained_run(path, TINY, POLICY, step=2, num_envs=4)
    return path


@pytest.fixture(scope="module")
def controllers(run_dir):
    return {"online": RobotController.from_run(run_dir, max_neighbours=K, max_obstacles=M),
            "fixed": RobotController.fixed(THETA, max_neighbours=K, max_obstacles=M)}


@pytest.fixture(scope="module")
def artifacts(controllers, tmp_path_factory):
    """{case: (folder, schema, loaded ExportedController)}."""
    out = {}
    for case, controller in controllers.items():
        folder = tmp_path_factory.mktemp(f"artifact_{case}")
        schema = artifact.export_controller(controller, folder)
        out[case] = (folder, schema, loader.load(folder))
    return out


def random_observation(seed: int) -> dict:
    """A robot in a 4 m square, its goal near (20%: reached) or far; 0-5 robots within
    sigma = 2 m (centre distance) and 0-2 beyond it, 0-3 obstacles within sigma (surface
    distance) and 0-2 beyond, in random order (so that K = 3, M = 2 slots truncate
    sometimes)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-2.0, 2.0, 2)
    goal = p + rng.uniform(-0.07, 0.07, 2) if rng.random() < 0.2 else rng.uniform(-3, 3, 2)

    def around(distances):
        angles = rng.uniform(0.0, 2 * np.pi, len(distances))
        return p + np.stack([np.cos(angles), np.sin(angles)], axis=-1) * distances[:, None]

    near, far = rng.integers(0, 6), rng.integers(0, 3)
    distance = rng.permutation(np.r_[rng.uniform(0.35, 1.95, near), rng.uniform(2.05, 4, far)])
    neighbours = [{"position": q.tolist(), "velocity": rng.uniform(-0.5, 0.5, 2).tolist(),
                   "radius": float(rng.uniform(0.1, 0.15))} for q in around(distance)]
    near, far = rng.integers(0, 4), rng.integers(0, 3)
    radii = rng.uniform(0.2, 0.6, near + far)
    surface = rng.permutation(np.r_[rng.uniform(0.25, 1.95, near), rng.uniform(2.05, 4, far)])
    obstacles = [{"centre": c.tolist(), "radius": float(r)}
                 for c, r in zip(around(surface + radii), radii, strict=True)]
    return {"position": p.tolist(), "velocity": rng.uniform(-0.5, 0.5, 2).tolist(),
            "goal": goal.tolist(), "radius": float(rng.uniform(0.1, 0.15)),
            "neighbours": neighbours, "obstacles": obstacles}


def assert_same_command(got: dict, want: dict, where: str = "") -> None:
    assert set(got) == set(want), where
    np.testing.assert_allclose(got["u"], want["u"], **TOL, err_msg=where)
    assert list(got["cbf_params"]) == list(want["cbf_params"]), where
    np.testing.assert_allclose(list(got["cbf_params"].values()),
                               list(want["cbf_params"].values()), **TOL, err_msg=where)
    np.testing.assert_allclose(got["delta"], want["delta"], **TOL, err_msg=where)
    for key in ("status", "solver_status", "truncated"):
        assert got[key] == want[key], (where, key)


SEEDS = range(12)


@pytest.mark.parametrize("case", ["online", "fixed"])
def test_exported_function_equals_the_in_process_controller(case, controllers, artifacts):
    controller, (_, _, loaded) = controllers[case], artifacts[case]
    statuses, truncated = set(), set()
    for seed in SEEDS:
        obs = random_observation(seed)
        want = controller.act(obs).to_dict()
        assert_same_command(loaded.act(obs), want, f"seed {seed}")
        statuses.add(want["status"])
        truncated.add(want["truncated"])
    # The observations exercise what they should.
    assert {"solved", "reached"} <= statuses and truncated == {True, False}
    if case == "online":  # the GNN's parameters depend on what the robot senses
        thetas = {tuple(loaded.act(random_observation(s))["cbf_params"].values())
                  for s in (0, 1, 2)}
        assert len(thetas) == 3


def test_loader_pads_and_checks_as_jcbf_robot_does(artifacts):
    _, schema, loaded = artifacts["fixed"]
    for seed in range(300):
        obs = random_observation(seed)
        inputs, truncated = loaded.pad(obs)
        padding = pad_observation(Observation.from_dict(obs), K, M, schema["sigma"])
        assert truncated == padding.truncated, seed
        for name, value in inputs.items():
            want = np.asarray(getattr(padding.view, name))
            assert value.dtype == want.dtype, (seed, name)
            np.testing.assert_array_equal(value, want, err_msg=f"seed {seed}, {name}")
        # What act() sends: the same observation padded straight into the packed buffer.
        assert loaded._pad_into_buffer(obs) == padding.truncated
        np.testing.assert_array_equal(loaded._buffer, padding.flat, err_msg=f"seed {seed}")


def _good() -> dict:
    return {"position": [0.0, 0.0], "velocity": [0.1, 0.0], "goal": [3.0, 0.0],
            "radius": 0.15,
            "neighbours": [{"position": [0.5, 0.0], "velocity": [0.0, 0.1], "radius": 0.15},
                           {"position": [0.0, 1.0], "velocity": [0.0, 0.0], "radius": 0.15}],
            "obstacles": [{"centre": [1.5, 0.5], "radius": 0.5}]}


NAN = float("nan")
BAD = [  # (the field the error must name, a change to a good observation)
    ("position", lambda d: d.update(position=[NAN, 0.0])),
    ("goal", lambda d: d.update(goal=[1.0, 2.0, 3.0])),
    ("velocity", lambda d: d.update(velocity="fast")),
    ("radius", lambda d: d.update(radius=0.0)),
    ("radius", lambda d: d.update(radius=True)),
    ("position", lambda d: d.update(position=[1e39, 0.0])),
    ("neighbours", lambda d: d.update(neighbours={"position": [1.0, 0.0]})),
    ("neighbours[1]", lambda d: d["neighbours"].__setitem__(1, [0.0, 1.0])),
    ("neighbours[1].position", lambda d: d["neighbours"][1].update(position=[0.0, NAN])),
    ("neighbours[0].position", lambda d: d["neighbours"][0].update(position=[0.0, 0.0])),
    ("neighbours[0].velocity", lambda d: d["neighbours"][0].update(velocity=[0.1])),
    ("neighbours[0].radius", lambda d: d["neighbours"][0].update(radius=-0.15)),
    ("neighbours[1].radius", lambda d: d["neighbours"][1].pop("radius")),
    ("neighbours[0].speed", lambda d: d["neighbours"][0].update(speed=1.0)),
    ("obstacles[0].centre", lambda d: d["obstacles"][0].update(centre=[float("inf"), 0.0])),
    ("obstacles[0].radius", lambda d: d["obstacles"][0].update(radius=-0.5)),
    ("obstacles[0].center", lambda d: d["obstacles"][0].update(center=[1.0, 1.0])),
    ("goal", lambda d: d.pop("goal")),
    ("heading", lambda d: d.update(heading=0.0)),
]


@pytest.mark.parametrize(("field", "change"), BAD, ids=[f"{i}-{f}" for i, (f, _) in
                                                        enumerate(BAD)])
def test_loader_refuses_a_bad_observation_naming_the_field(artifacts, field, change):
    _, _, loaded = artifacts["fixed"]
    data = _good()
    change(data)
    with pytest.raises(loader.InputError) as err:
        loaded.act(data)
    assert err.value.field == field and str(err.value).startswith(field)
    with pytest.raises(InputError) as ref:  # the same field as jcbf.robot's own check
        Observation.from_dict(data)
    assert ref.value.field == field


def test_loader_refuses_bad_padded_inputs_and_folders(artifacts, tmp_path):
    _, _, loaded = artifacts["fixed"]
    inputs, _ = loaded.pad(_good())
    with pytest.raises(loader.InputError, match=r"^neighbour_radii must have shape \[3\]"):
        loaded.act_padded({**inputs, "neighbour_radii": np.zeros(4, np.float32)})
    with pytest.raises(loader.InputError, match=r"^goal must be finite"):
        loaded.act_padded({**inputs, "goal": np.array([NAN, 0.0], np.float32)})
    with pytest.raises(loader.InputError, match="^observation must be an object"):
        loaded.act([1, 2])
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / "schema.json").write_text(json.dumps(artifacts["fixed"][1]))
    (damaged / "controller.jax").write_bytes(b"\0garbage")
    for folder, message in ((tmp_path / "missing", "is not a folder"),
                            (tmp_path, "is not an exported controller: no schema.json"),
                            (damaged, "has an unreadable controller.jax")):
        with pytest.raises(loader.InputError, match=message) as err:
            loader.load(folder)
        assert err.value.field == "controller"


def test_schema_describes_the_artifact(artifacts, run_dir):
    folder, schema, _ = artifacts["online"]
    on_disk = json.loads((folder / "schema.json").read_text())
    assert on_disk == schema
    assert sorted(p.name for p in folder.iterdir()) == ["controller.jax", "loader.py",
                                                        "schema.json"]
    assert (folder / "loader.py").read_text() == open(loader.__file__).read()
    assert schema["source"] == {"policy": "online", "run": str(run_dir), "step": 2}
    assert schema["policy_config"]["hidden"] == 16
    assert (schema["max_neighbours"], schema["max_obstacles"], schema["sigma"]) == (K, M, 2.0)
    assert schema["platforms"][0] == "cpu" and "cpu" not in schema["platforms_failed"]
    # Every requested platform is either lowered for or has its failure recorded.
    assert set(schema["platforms"]) | set(schema["platforms_failed"]) == {"cpu", "cuda"}
    shapes = {i["name"]: (i["shape"], i["dtype"]) for i in schema["inputs"]}
    assert shapes["neighbour_positions"] == ([K, 2], "float32")
    assert shapes["obstacle_mask"] == ([M], "bool")
    assert [o["name"] for o in schema["outputs"]] == ["u", "cbf_params", "status", "delta",
                                                      "reached"]
    assert schema["status_codes"] == {"0": "solved", "1": "infeasible", "2": "unconverged"}
    assert artifacts["fixed"][1]["source"] == {"policy": "fixed", "cbf_params": [
        pytest.approx(v) for v in THETA]}


def test_a_platform_that_fails_to_lower_is_left_out_and_recorded(controllers, tmp_path,
                                                                 monkeypatch):
    real = artifact._export

    def no_cuda(fn, platforms, avals):
        if "cuda" in platforms:
            raise RuntimeError("no cuda lowering here\nsecond line")
        return real(fn, platforms, avals)

    monkeypatch.setattr(artifact, "_export", no_cuda)
    schema = artifact.export_controller(controllers["fixed"], tmp_path, "cpu,cuda")
    assert schema["platforms"] == ["cpu"]
    assert schema["platforms_failed"] == {"cuda": "RuntimeError: no cuda lowering here"}
    with pytest.raises(InputError, match="lowering failed for every platform") as err:
        artifact.export_controller(controllers["fixed"], tmp_path / "b", "cuda")
    assert err.value.field == "platforms" and not (tmp_path / "b").exists()
    with pytest.raises(InputError) as err:
        artifact.parse_platforms("cpu,gpu")
    assert err.value.field == "platforms"


# -- a process with jax alone --------------------------------------------------------------

LOADER_SCRIPT = textwrap.dedent("""
    import json, sys
    folder = sys.argv[1]
    sys.path.insert(0, folder)
    import loader
    ctrl = loader.load(folder)
    commands = [ctrl.act(obs) for obs in json.loads(sys.stdin.read())]
    heavy = sorted(m for m in sys.modules
                   if m.split(".")[0] in ("flax", "optax", "orbax", "jcbf", "jaxopt"))
    assert not heavy, heavy
    assert loader.__file__.startswith(folder), loader.__file__
    print(json.dumps(commands))
""")


@pytest.mark.parametrize("case", ["online"])
def test_the_artifact_runs_in_a_process_with_jax_alone(case, controllers, artifacts,
                                                       tmp_path):
    folder = artifacts[case][0]
    observations = [random_observation(seed) for seed in SEEDS]
    proc = subprocess.run([sys.executable, "-c", LOADER_SCRIPT, str(folder)],
                          input=json.dumps(observations), capture_output=True, text=True,
                          cwd=tmp_path, env=SUBPROCESS_ENV, timeout=300)
    assert proc.returncode == 0, proc.stderr
    commands = json.loads(proc.stdout)
    for seed, obs, got in zip(SEEDS, observations, commands, strict=True):
        assert_same_command(got, controllers[case].act(obs).to_dict(), f"seed {seed}")


# -- python -m jcbf.export -----------------------------------------------------------------


def test_cli_writes_the_artifact(run_dir, tmp_path, capsys):
    out = tmp_path / "fixed"
    code = export_cli.main(["--fixed", *map(str, THETA), "--out", str(out),
                            "--max-neighbours", str(K), "--max-obstacles", str(M),
                            "--platforms", "cpu"])
    assert code == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["platforms"] == ["cpu"] and printed["source"]["policy"] == "fixed"
    schema = json.loads((out / "schema.json").read_text())
    assert (schema["max_neighbours"], schema["max_obstacles"]) == (K, M)
    assert (out / "controller.jax").stat().st_size > 0 and (out / "loader.py").exists()

    # The real entry point, from a checkpoint, default slots (8 and 8).
    out = tmp_path / "online"
    proc = subprocess.run([sys.executable, "-m", "jcbf.export", "--checkpoint", str(run_dir),
                           "--step", "2", "--out", str(out)], capture_output=True, text=True,
                          env=SUBPROCESS_ENV, timeout=300)
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout.strip().splitlines()[-1])
    assert printed["source"] == {"policy": "online", "run": str(run_dir), "step": 2}
    assert (printed["max_neighbours"], printed["max_obstacles"]) == (8, 8)
    assert json.loads((out / "schema.json").read_text())["source"] == printed["source"]


@pytest.mark.parametrize(("args", "expected"), [
    (["--checkpoint", "{tmp}/missing"], "--checkpoint: "),
    (["--checkpoint", "{tmp}"], "--checkpoint: "),
    (["--checkpoint", "{run}", "--step", "7"], "--step 7: no such checkpoint"),
    (["--fixed", "0", "1", "1", "1"], "--fixed ZETA_A must be"),
    (["--fixed", "1", "1", "1", "0.5"], "--fixed ETA_O must be"),
    (["--fixed", "1", "nan", "1", "1"], "--fixed ZETA_O must be"),
    (["--fixed", "1", "x", "1", "1"], "argument --fixed: invalid float value: 'x'"),
    (["--fixed", "1", "1", "1"], "argument --fixed: expected 4 arguments"),
    (["--fixed", "1", "1", "1", "1", "--step", "2"], "--step can only be used with"),
    (["--fixed", "1", "1", "1", "1", "--max-neighbours", "0"], "--max-neighbours must be"),
    (["--fixed", "1", "1", "1", "1", "--platforms", "cpu,gpu"], "--platforms must be"),
    (["--fixed", "1", "1", "1", "1", "--out", "{tmp}/file"], "--out: "),
    ([], "one of the arguments --checkpoint --fixed is required"),
])
def test_cli_refuses_bad_input_with_one_line(args, expected, run_dir, tmp_path, capsys):
    (tmp_path / "file").write_text("not a folder")
    args = [a.format(tmp=tmp_path, run=run_dir) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "out")]
    assert export_cli.main(args) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert expected in lines[0]
    assert not (tmp_path / "out").exists() and captured.out == ""


def test_cli_refusal_in_a_real_process(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "jcbf.export", "--fixed", "1", "1", "1",
                           "0.5", "--out", str(tmp_path / "out")], capture_output=True,
                          text=True, env=SUBPROCESS_ENV, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --fixed ETA_O must be a finite number >= 1, got 0.5"]


# -- python -m jcbf.robot serve ------------------------------------------------------------


@pytest.mark.parametrize("source", ["controller", "checkpoint", "loader.py"])
def test_serve_answers_every_line_and_keeps_serving(source, controllers, artifacts, run_dir):
    good = [random_observation(seed) for seed in (0, 3)]
    nan = json.dumps(good[0]).replace(json.dumps(good[0]["velocity"]), "[NaN, 0.0]", 1)
    lines = [json.dumps(good[0]), "{not json", nan, json.dumps(good[1])]
    folder = artifacts["online"][0]
    command = {
        "controller": ["-m", "jcbf.robot", "serve", "--controller", str(folder)],
        "checkpoint": ["-m", "jcbf.robot", "serve", "--checkpoint", str(run_dir),
                       "--max-neighbours", str(K), "--max-obstacles", str(M)],
        # The artifact's own server (jax only), its folder by default.
        "loader.py": [str(folder / "loader.py")]}[source]
    proc = subprocess.run([sys.executable, *command], input="\n".join(lines) + "\n",
                          capture_output=True, text=True, env=SUBPROCESS_ENV, timeout=300)
    assert proc.returncode == 0, proc.stderr
    replies = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(replies) == 4
    assert replies[1]["field"] == "observation" and "not valid JSON" in replies[1]["error"]
    assert replies[2] == {"field": "velocity",
                          "error": "velocity must be 2 finite numbers, got [nan, 0.0]"}
    for obs, reply in zip(good, (replies[0], replies[3]), strict=True):
        assert_same_command(reply, controllers["online"].act(obs).to_dict())


def test_serve_flushes_each_answer_before_the_next_line(artifacts):
    """A client that waits for each answer before sending the next line is served."""
    proc = subprocess.Popen([sys.executable, "-m", "jcbf.robot", "serve", "--controller",
                             str(artifacts["fixed"][0])], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=SUBPROCESS_ENV)
    try:
        for seed in (1, 2):
            proc.stdin.write(json.dumps(random_observation(seed)) + "\n")
            proc.stdin.flush()
            assert set(json.loads(proc.stdout.readline())) >= {"u", "status"}
        proc.stdin.close()
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stderr.close()


@pytest.mark.parametrize(("args", "expected"), [
    (["serve", "--controller", "{tmp}/missing"], "error: --controller: '{tmp}/missing' is not"),
    (["serve", "--controller", "{tmp}"], "error: --controller: '{tmp}' is not an exported"),
    (["serve", "--controller", "{tmp}", "--step", "2"], "error: --step cannot be used with"),
    (["serve", "--checkpoint", "{tmp}"], "error: --checkpoint: "),
    (["serve"], "error: one of the arguments --controller --checkpoint is required"),
    ([], "error: the following arguments are required: COMMAND"),
])
def test_serve_refuses_what_it_cannot_load(args, expected, tmp_path, capsys):
    args = [a.format(tmp=tmp_path) for a in args]
    assert robot_cli.main(args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(expected.format(tmp=tmp_path)), lines


def test_standalone_loader_refuses_what_it_cannot_load(tmp_path, capsys):
    assert loader.main([str(tmp_path)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"error: controller: '{tmp_path}' is not an exported controller: no schema.json"]
    assert loader.main(["a", "b"]) == 2
    assert capsys.readouterr().err.startswith("usage: python loader.py [FOLDER]")


# -- the server under hostile input (issue 27) ---------------------------------------------


def test_bounded_lines_skips_an_oversized_line_without_holding_it():
    big = b"x" * (3 * loader.MAX_LINE_BYTES + 5) + b"\n"
    stream = io.BytesIO(b'{"a": 1}\n' + big + b"tail without newline")
    lines = list(loader.bounded_lines(stream))
    assert lines[0] == b'{"a": 1}\n'
    assert isinstance(lines[1], loader._Oversized) and lines[1].length == len(big)
    assert lines[2] == b"tail without newline" and len(lines) == 3


def test_serve_reports_an_internal_error_and_goes_on():
    def act(data):
        if data == {"boom": True}:
            raise RuntimeError("a bug")
        return {"ok": data}

    out, report = io.StringIO(), io.StringIO()
    stats = loader.serve(act, [b'{"boom": true}\n', b'{"x": 1}\n'], out, report=report)
    replies = [json.loads(line) for line in out.getvalue().splitlines()]
    assert replies == [{"error": "internal error: RuntimeError: a bug", "field": None},
                       {"ok": {"x": 1}}]
    assert (stats["lines"], stats["commands"], stats["errors"]) == (2, 1, 1)
    assert report.getvalue().startswith("served 2 lines (1 commands, 1 errors) in ")


@pytest.mark.parametrize("source", ["controller", "loader.py"])
def test_serve_survives_hostile_input(source, artifacts, controllers):
    """Every line gets one answer in order, the server exits 0 at the end of input with
    its rate on stderr, and never prints a traceback."""
    good = random_observation(5)
    text = json.dumps(good)
    nested = "[" * 100_000 + "]" * 100_000
    hostile = [
        ("observation", b"{\"position\": [0.0, 2.5], \"veloc"),      # partial line
        ("observation", b"x" * 1_000_000),                           # 1 MB of junk
        ("observation", b"[" * (loader.MAX_LINE_BYTES + 10)),         # over the limit
        ("velocity", text.replace(json.dumps(good["velocity"]), "[NaN, 0.0]", 1).encode()),
        ("goal", text.replace(json.dumps(good["goal"]), "[Infinity, 0.0]", 1).encode()),
        ("radius", json.dumps({k: v for k, v in good.items() if k != "radius"}).encode()),
        ("spin", json.dumps({**good, "spin": 1.0}).encode()),        # an extra field
        ("neighbours[0].radius", json.dumps(
            {**good, "neighbours": [{"position": [1.0, 1.0], "velocity": [0, 0]}]}).encode()),
        ("observation", b"[1, 2, 3]"),                               # JSON, not an object
        ("observation", nested.encode()),                            # nested too deep
        ("observation", b"\xff\xfe not utf-8"),
        ("observation", b""),                                        # a blank line
        (None, text.encode()),                                       # and still serving
    ]
    folder = artifacts["online"][0]
    command = {"controller": ["-m", "jcbf.robot", "serve", "--controller", str(folder)],
               "loader.py": [str(folder / "loader.py")]}[source]
    # The last line is good and ends without a newline; then stdin closes.
    stdin = b"\n".join(line for _, line in hostile)
    proc = subprocess.run([sys.executable, *command], input=stdin, capture_output=True,
                          env=SUBPROCESS_ENV, timeout=300)
    stderr = proc.stderr.decode()
    assert proc.returncode == 0 and "Traceback" not in stderr, stderr
    assert len(stderr.strip().splitlines()) == 1
    assert stderr.startswith(f"served {len(hostile)} lines (1 commands, ")
    replies = [json.loads(line) for line in proc.stdout.decode().splitlines()]
    assert len(replies) == len(hostile)
    for (field, _), reply in zip(hostile[:-1], replies, strict=False):
        assert reply.get("field") == field, reply
        assert reply["error"].count("\n") == 0 and len(reply["error"]) < 400
    assert "longer than" in replies[2]["error"]
    assert_same_command(replies[-1], controllers["online"].act(good).to_dict())


def test_serve_exits_cleanly_when_the_client_stops_reading(artifacts):
    proc = subprocess.Popen([sys.executable, "-m", "jcbf.robot", "serve", "--controller",
                             str(artifacts["fixed"][0])], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=SUBPROCESS_ENV)
    try:
        proc.stdin.write((json.dumps(random_observation(1)) + "\n").encode())
        proc.stdin.flush()
        assert b"u" in proc.stdout.readline()
        proc.stdout.close()  # the client goes away
        try:
            proc.stdin.write((json.dumps(random_observation(2)) + "\n").encode() * 50)
            proc.stdin.close()
        except BrokenPipeError:  # the server has already stopped: that is the point
            pass
        assert proc.wait(timeout=60) == 0
        assert b"Traceback" not in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()


@pytest.mark.parametrize(("field", "change"), BAD, ids=[f"{i}-{f}" for i, (f, _) in
                                                        enumerate(BAD)])
def test_loader_fast_check_accepts_nothing_the_field_checks_refuse(field, change):
    data = _good()
    change(data)
    assert loader.fast_check(data, 1e-9) is None


def test_loader_fast_check_gives_the_field_checks_values():
    for seed in range(100):
        obs = random_observation(seed)
        fast = loader.fast_check(obs, 1e-9)
        slow = loader.check_observation(obs, 1e-9)
        assert fast is not None and fast.keys() == slow.keys()
        for name in slow:
            np.testing.assert_array_equal(fast[name], slow[name], err_msg=name)
