"""Tests of the animation (jcbf.plot.animate), the HTML viewer (jcbf.plot.html), driven in
headless Chromium over the DevTools protocol, their CLI flags and the --html outputs of
evaluate and sweep.

The rollouts are built by hand: agents on straight lines at known positions, a known
infeasible stretch and a known overlap, so that every frame and every drawn disk can be
checked against the positions it must show.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image

from jcbf.cli.plot import main
from jcbf.plot import RolloutAnimation, animate_rollout, viewer_html, write_viewer
from jcbf.plot.playback import default_stride, frame_steps, infeasible, overlapping
from jcbf.plot.style import DPI, INFEASIBLE_COLOR, agent_colors
from jcbf.rollout.records import save_rollout, validate_record

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"

# The hand-made rollout: agent i goes from START[i] to GOAL[i] in a straight line,
# position at t = start + (goal - start) * t / T.
STARTS = np.array([[-2.0, 1.5], [0.0, 1.5], [2.0, 1.5]])
GOALS = np.array([[-2.0, -1.5], [0.0, -1.5], [2.0, -1.5]])
OBSTACLE = np.array([[0.0, 0.0]])  # on agent 1's line: it overlaps in mid-episode
RADIUS, OBSTACLE_RADIUS = 0.15, 0.3
INFEASIBLE = (0, slice(10, 20))  # agent 0's QP fails on steps 10..19


def line_record(t: int = 60, n: int = 3, starts=STARTS, goals=GOALS) -> dict[str, np.ndarray]:
    starts, goals = np.asarray(starts, float)[:n], np.asarray(goals, float)[:n]
    frac = np.arange(t + 1, dtype=float)[:, None, None] / t
    positions = starts[None] + (goals - starts)[None] * frac  # [T+1, N, 2]
    feasible = np.ones((t, n), bool)
    feasible[INFEASIBLE[1], INFEASIBLE[0]] = False
    reached = np.zeros((t + 1, n), bool)
    reached[-1] = True
    phase = np.linspace(0.0, 3.0, t)[:, None] + np.arange(n)
    zeta = 10 ** np.sin(phase)
    eta = 1.5 + 0.5 * np.cos(phase)
    record = {
        "positions": positions,
        "controls": np.diff(positions, axis=0) / 0.05,
        "cbf_params": np.stack([zeta, zeta[:, ::-1], eta, eta[:, ::-1]], axis=-1),
        "feasible": feasible,
        "reached": reached,
        "goals": goals,
        "obstacles": OBSTACLE.copy(),
        "agent_radii": np.full(n, RADIUS),
        "obstacle_radii": np.full(1, OBSTACLE_RADIUS),
        "dt": np.float64(0.05),
        "u_max": np.float64(1.0),
        "sigma": np.float64(2.0),
        "xi": np.float64(10.0),
        "eps": np.float64(1.0),
        "goal_tol": np.float64(0.1),
    }
    validate_record(record)
    return record


def rgb255(color) -> np.ndarray:
    return np.array(to_rgb(color)) * 255


def close(pixel, color, tol: float = 14) -> bool:
    return bool(np.all(np.abs(np.asarray(pixel[:3], float) - rgb255(color)) <= tol))


# ---------------------------------------------------------------- shared helpers


def test_frame_steps_and_default_stride():
    assert frame_steps(10, 3).tolist() == [0, 3, 6, 9, 10]  # the last step is added
    assert frame_steps(9, 3).tolist() == [0, 3, 6, 9]
    assert frame_steps(0, 4).tolist() == [0]
    assert default_stride(500) == 9 and 50 <= len(frame_steps(500)) <= 80
    assert default_stride(750) == 13 and 50 <= len(frame_steps(750)) <= 80
    assert default_stride(5) == 1


def test_status_flags():
    rec = line_record()
    bad = infeasible(rec)
    assert bad.shape == (61, 3)
    assert bad[10:20, 0].all() and bad.sum() == 10
    over = overlapping(rec)
    # Agent 1 (x = 0) overlaps the obstacle while |y| < 0.45: y = 1.5 - 3 t / 60.
    ys = 1.5 - 3 * np.arange(61) / 60
    assert (over[:, 1] == (np.abs(ys) < RADIUS + OBSTACLE_RADIUS)).all()
    assert not over[:, [0, 2]].any()
    # Two agents closer than the sum of their radii overlap each other.
    rec["positions"][5, 2] = rec["positions"][5, 0] + [0.2, 0.0]
    over = overlapping(rec)
    assert over[5, 0] and over[5, 2] and not over[4, 0]


# ---------------------------------------------------------------- GIF


def test_gif_frames_show_the_strided_steps(tmp_path):
    rec = line_record()
    stride = 7
    out = animate_rollout(rec, tmp_path / "a.gif", stride=stride)
    steps = frame_steps(60, stride)
    assert steps.tolist() == [0, 7, 14, 21, 28, 35, 42, 49, 56, 60]
    assert infeasible(rec)[steps, 0].sum() == 1  # frame 2 (step 14) has the red disk
    anim = RolloutAnimation(rec, stride=stride)  # same figure, same world -> pixel map
    colors = agent_colors(3)
    with Image.open(out) as im:
        assert im.n_frames == len(steps)
        assert im.size == anim.size == (round(10.0 * DPI), round(4.6 * DPI))
        for k, t in enumerate(steps):
            im.seek(k)
            frame = np.asarray(im.convert("RGB"))
            for i in range(3):
                col, row = anim.world_to_pixel(rec["positions"][t, i]).astype(int)
                if infeasible(rec)[t, i]:
                    # Red disk (with a white cross through its centre): look left of it.
                    r_px = anim.world_to_pixel(rec["positions"][t, i] + [RADIUS, 0])[0] - col
                    pixel = frame[row, int(col - 0.7 * r_px)]
                    assert close(pixel, INFEASIBLE_COLOR), (k, i, pixel)
                else:
                    assert close(frame[row, col], colors[i]), (k, i, frame[row, col])
                # Two strides ahead is where the agent is not yet (trails only go back).
                if t + 2 * stride <= 60:
                    ahead = anim.world_to_pixel(rec["positions"][t + 2 * stride, i]).astype(int)
                    assert not close(frame[ahead[1], ahead[0]], colors[i]), (k, i)
    assert [p.name for p in tmp_path.iterdir()] == ["a.gif"]  # atomic: no temporary left


def test_mp4_needs_ffmpeg(tmp_path, monkeypatch, capsys):
    rollout = save_rollout(tmp_path / "r.npz", line_record(t=8))
    import jcbf.plot.animate as animate
    monkeypatch.setattr(animate.shutil, "which", lambda name: None)
    assert main([str(rollout), "--animate", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and len(err.splitlines()) == 1
    assert "ffmpeg is not installed" in err
    assert not (tmp_path / "a.mp4").exists()


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg not installed")
def test_mp4_with_ffmpeg(tmp_path):
    out = animate_rollout(line_record(t=12), tmp_path / "a.mp4", stride=3)
    assert out.stat().st_size > 1000 and out.read_bytes()[4:8] == b"ftyp"


# ---------------------------------------------------------------- HTML, static


def embedded_data(page: str) -> dict:
    m = re.search(r'<script id="jcbf-data" type="application/json">(.*?)</script>', page, re.S)
    assert m is not None
    return json.loads(m.group(1))


def test_html_is_self_contained(tmp_path):
    rec = line_record()
    page = viewer_html(rec, labels=["x</script><b>"], title="t <i>")
    # No network: nothing to fetch, no URL at all.
    assert not re.search(r"(src|href)\s*=", page, re.I)
    assert "http://" not in page and "https://" not in page
    # The labels cannot close the data block; the title is escaped.
    assert page.count("</script>") == 2
    assert "<title>t &lt;i&gt;</title>" in page
    data = embedded_data(page)
    panel = data["panels"][0]
    assert panel["label"] == "x</script><b>"
    assert np.allclose(panel["positions"], np.round(rec["positions"], 4), atol=0)
    assert panel["feasible"][0][10:20] == "0" * 10 and panel["feasible"][1] == "1" * 60
    assert data["colors"]["agents"][0] == "#1f77b4"


def test_html_compare_needs_the_same_agents(tmp_path):
    with pytest.raises(ValueError, match="compare has 2 agents and the rollout 3"):
        write_viewer(line_record(), tmp_path / "v.html", compare=line_record(n=2))
    with pytest.raises(ValueError, match="labels needs one name per rollout"):
        write_viewer(line_record(), tmp_path / "v.html", compare=line_record(), labels=["a"])
    assert not (tmp_path / "v.html").exists()


# ---------------------------------------------------------------- HTML in Chromium


class DevTools:
    """A minimal Chrome DevTools Protocol client over the browser's websocket (flattened
    sessions): commands wait for their reply; events are kept in `events`."""

    def __init__(self, url: str):
        import websocket  # websocket-client (the dev extra)

        self.ws = websocket.create_connection(url, timeout=20, suppress_origin=True)
        self.next_id = 0
        self.events: list[dict] = []
        self.session: str | None = None

    def call(self, method: str, **params):
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params}
        if self.session is not None:
            msg["sessionId"] = self.session
        self.ws.send(json.dumps(msg))
        while True:
            reply = json.loads(self.ws.recv())
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_event(self, method: str, timeout: float = 15.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for ev in self.events:
                if ev.get("method") == method:
                    self.events.remove(ev)
                    return ev
            self.events.append(json.loads(self.ws.recv()))
        raise TimeoutError(method)

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True,
                           awaitPromise=True)
        assert "exceptionDetails" not in result, result["exceptionDetails"]
        return result["result"].get("value")

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and error log entries seen so far."""
        out = []
        for ev in self.events:
            method, params = ev.get("method"), ev.get("params", {})
            if method == "Runtime.consoleAPICalled" and params.get("type") == "error":
                out.append(json.dumps(params.get("args")))
            elif method == "Runtime.exceptionThrown":
                out.append(json.dumps(params.get("exceptionDetails")))
            elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
                out.append(params["entry"].get("text", ""))
        return out


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """Headless Chromium on about:blank, one page attached, Runtime/Log/Page enabled."""
    if not os.access(CHROMIUM, os.X_OK):
        pytest.skip("chromium not installed: apt-get install chromium (see .ci/run)")
    pytest.importorskip("websocket", reason="pip install websocket-client (the dev extra)")
    tmp = tmp_path_factory.mktemp("chromium")
    log = tmp / "stderr.txt"
    with open(log, "wb") as err:
        proc = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu",
             "--remote-debugging-port=0", f"--user-data-dir={tmp / 'profile'}",
             "--no-first-run", "--no-default-browser-check", "--disable-extensions",
             "--window-size=1280,1000", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
            start_new_session=True)  # its own process group: the teardown ends all of it
    devtools = None
    try:
        deadline = time.monotonic() + 20
        url = None
        while url is None and time.monotonic() < deadline and proc.poll() is None:
            m = re.search(r"DevTools listening on (ws://\S+)", log.read_text(errors="replace"))
            url = m.group(1) if m else time.sleep(0.1)
        assert url, f"chromium did not start: {log.read_text(errors='replace')[-2000:]}"
        devtools = DevTools(url)
        pages = [t for t in devtools.call("Target.getTargets")["targetInfos"]
                 if t["type"] == "page"]
        devtools.session = devtools.call("Target.attachToTarget", targetId=pages[0]["targetId"],
                                         flatten=True)["sessionId"]
        for domain in ("Runtime", "Log", "Page"):
            devtools.call(f"{domain}.enable")
        devtools.call("Emulation.setDeviceMetricsOverride", width=1280, height=1000,
                      deviceScaleFactor=1, mobile=False)
        yield devtools
    finally:
        if devtools is not None:
            devtools.ws.close()
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the browser and its renderers
        except ProcessLookupError:
            pass
        proc.wait(timeout=10)


def open_page(devtools: DevTools, path: Path) -> None:
    devtools.events.clear()
    devtools.call("Page.navigate", url=path.resolve().as_uri())
    devtools.wait_event("Page.loadEventFired")


def slide_to(devtools: DevTools, k: int) -> int:
    """Step the real range input to k, as a user would (value + an 'input' event)."""
    return devtools.evaluate(f"""(() => {{
        const s = document.querySelector('input[type=range]');
        s.value = String({k});
        s.dispatchEvent(new Event('input', {{bubbles: true}}));
        return window.jcbfViewer.getStep();
    }})()""")


def screenshot(devtools: DevTools) -> np.ndarray:
    png = base64.b64decode(devtools.call("Page.captureScreenshot", format="png")["data"])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def canvas_origin(devtools: DevTools, panel: int) -> tuple[float, float]:
    return tuple(devtools.evaluate(
        f"(() => {{ const c = document.querySelectorAll('canvas.world')[{panel}];"
        " const r = c.getBoundingClientRect();"
        " return [r.left + c.clientLeft, r.top + c.clientTop]; })()"))


def expected_pixels(transform: dict, world: np.ndarray) -> np.ndarray:
    world = np.asarray(world, float)
    return np.stack([transform["pad"] + (world[..., 0] - transform["xmin"]) * transform["scale"],
                     transform["pad"] + (transform["ymax"] - world[..., 1]) * transform["scale"]],
                    axis=-1)


def test_viewer_in_chromium(browser, tmp_path):
    rec = line_record()
    page = write_viewer(rec, tmp_path / "v.html", labels=["online"])
    open_page(browser, page)
    k = 14  # agent 0 infeasible, agents 1 and 2 plain (agent 1 overlaps from step 21)
    before = browser.evaluate("window.jcbfViewer.drawCount()")
    assert slide_to(browser, k) == k
    assert browser.evaluate("window.jcbfViewer.drawCount()") > before  # the input redrew
    assert browser.errors() == []

    drawn = browser.evaluate("window.jcbfViewer.drawnPositions(0)")
    transform = browser.evaluate("window.jcbfViewer.transform()")
    assert [d["agent"] for d in drawn] == [0, 1, 2]
    world = np.array([d["world"] for d in drawn])
    pixels = np.array([d["pixel"] for d in drawn])
    assert np.allclose(world, rec["positions"][k], atol=1e-4)
    assert np.allclose(pixels, expected_pixels(transform, rec["positions"][k]), atol=0.5)

    shot = screenshot(browser)
    assert shot.shape[:2] == (1000, 1280)
    assert len(np.unique(shot.reshape(-1, 3)[::7], axis=0)) > 8  # not blank
    left, top = canvas_origin(browser, 0)
    colors = agent_colors(3)
    for i in (1, 2):
        x, y = int(left + pixels[i, 0]), int(top + pixels[i, 1])
        assert close(shot[y, x], colors[i], tol=6), (i, shot[y, x])
    r_px = RADIUS * transform["scale"]
    x, y = int(left + pixels[0, 0] - 0.7 * r_px), int(top + pixels[0, 1])
    assert close(shot[y, x], INFEASIBLE_COLOR, tol=6), shot[y, x]

    # A real click on agent 1 selects it and reports its status; at step 25 it overlaps.
    for kind in ("mousePressed", "mouseReleased"):
        browser.call("Input.dispatchMouseEvent", type=kind, x=left + pixels[1, 0],
                     y=top + pixels[1, 1], button="left", clickCount=1)
    assert browser.evaluate("window.jcbfViewer.selected()") == {"panel": 0, "agent": 1}
    slide_to(browser, 25)
    status = browser.evaluate("window.jcbfViewer.status(0, 1, 25)")
    assert status == {"step": 25, "qp": "QP solved", "solved": True, "infeasible": False,
                      "reached": False, "overlapping": True}
    text = browser.evaluate("document.getElementById('status').textContent")
    assert "agent 1 (online) at step 25: QP solved" in text and "overlapping: yes" in text
    assert browser.evaluate("window.jcbfViewer.status(0, 0, 12).infeasible") is True
    assert browser.evaluate("window.jcbfViewer.status(0, 2, 60).reached") is True
    assert slide_to(browser, 10_000) == 60  # clamped to the last step
    assert browser.errors() == []


def test_viewer_compare_in_chromium(browser, tmp_path):
    a, b = line_record(t=60), line_record(t=40)
    page = write_viewer(a, tmp_path / "cmp.html", compare=b, labels=["online", "fixed"])
    open_page(browser, page)
    assert browser.evaluate("window.jcbfViewer.numPanels()") == 2
    assert browser.evaluate("window.jcbfViewer.numSteps()") == 60
    transform = browser.evaluate("window.jcbfViewer.transform()")
    for k, kb in ((30, 30), (50, 40)):  # the shorter rollout holds its last state
        assert slide_to(browser, k) == k
        for panel, rec, t in ((0, a, k), (1, b, kb)):
            drawn = browser.evaluate(f"window.jcbfViewer.drawnPositions({panel})")
            pixels = np.array([d["pixel"] for d in drawn])
            assert np.allclose(pixels, expected_pixels(transform, rec["positions"][t]), atol=0.5)
    caps = browser.evaluate("[...document.querySelectorAll('figcaption')].map(e => e.textContent)")
    assert caps == ["online (60 steps)", "fixed (40 steps)"]
    # Play runs the clock (2x real time by default) until paused.
    slide_to(browser, 0)
    browser.evaluate("window.jcbfViewer.play()")
    time.sleep(0.5)
    assert browser.evaluate("window.jcbfViewer.isPlaying()") is True
    browser.evaluate("window.jcbfViewer.pause()")
    assert browser.evaluate("window.jcbfViewer.getStep()") > 0
    assert browser.evaluate("document.getElementById('slider').value") == str(
        browser.evaluate("window.jcbfViewer.getStep()"))
    assert browser.errors() == []


# ---------------------------------------------------------------- CLI


def one_line_error(code: int, capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("error: ") and len(err.splitlines()) == 1, err
    return err


def test_cli_writes_each_output(tmp_path, capsys):
    a = save_rollout(tmp_path / "online.npz", line_record(t=12))
    b = save_rollout(tmp_path / "fixed.npz", line_record(t=10))
    assert main([str(a), "--animate", str(tmp_path / "a.gif"), "--stride", "5"]) == 0
    with Image.open(tmp_path / "a.gif") as im:
        assert im.n_frames == 4  # steps 0, 5, 10, 12
    assert main([str(a), "--html", str(tmp_path / "v.html"), "--compare", str(b)]) == 0
    data = embedded_data((tmp_path / "v.html").read_text())
    assert [p["label"] for p in data["panels"]] == ["online", "fixed"]
    assert capsys.readouterr().out.split() == [str(tmp_path / "a.gif"), str(tmp_path / "v.html")]


@pytest.mark.parametrize("args, needle", [
    (["--animate", "OUT/a.gif", "--stride", "0"], "--stride must be an integer >= 1, got 0"),
    (["--out", "OUT/f.png", "--html", "OUT/v.html"], "exactly one output"),
    ([], "exactly one output"),
    (["--animate", "OUT/a.png"], "--animate 'OUT/a.png' must end in .gif or .mp4"),
    (["--html", "OUT/v.htm"], "must end in .html"),
    (["--html", "OUT/v.html", "--stride", "3"], "--stride applies to --animate only"),
    (["--animate", "OUT/a.gif", "--compare", "ROLLOUT"], "--compare applies to --html only"),
    (["--html", "OUT/v.html", "--compare", "TWO"], "--compare has 2 agents and the rollout 3"),
    (["--html", "OUT/v.html", "--labels", "a", "b"], "--labels needs one name per rollout"),
    (["--animate", "BLOCKER/a.gif"], "cannot write animation"),
    (["--html", "BLOCKER/v.html"], "cannot write viewer"),
])
def test_cli_bad_input(args, needle, tmp_path, capsys):
    rollout = save_rollout(tmp_path / "r.npz", line_record(t=8))
    two = save_rollout(tmp_path / "two.npz", line_record(t=8, n=2))
    (tmp_path / "blocker").write_text("a file, not a folder")
    out = tmp_path / "out"
    args = [a.replace("OUT", str(out)).replace("BLOCKER", str(tmp_path / "blocker"))
            .replace("ROLLOUT", str(rollout)).replace("TWO", str(two)) for a in args]
    needle = needle.replace("OUT", str(out))
    err = one_line_error(main([str(rollout), *args]), capsys)
    assert needle in err, err
    assert not out.exists() or list(out.iterdir()) == []


def test_cli_scenario_mode_is_png_only(tmp_path, capsys):
    err = one_line_error(main(["--scenario", "poc", "--html", str(tmp_path / "v.html")]), capsys)
    assert "--html draws a rollout" in err


def test_cli_not_a_rollout(tmp_path, capsys):
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    (tmp_path / "text.npz").write_text("not a zip")
    out = tmp_path / "v.html"
    for name, needle in (("text.npz", "not a readable .npz"), ("absent.npz", "does not exist")):
        err = one_line_error(main([str(tmp_path / name), "--html", str(out)]), capsys)
        assert needle in err, err
    # Through `python -m jcbf.plot`, as a user runs it.
    proc = subprocess.run(
        [sys.executable, "-m", "jcbf.plot", str(tmp_path / "other.npz"), "--animate",
         str(tmp_path / "a.gif")], cwd=REPO, capture_output=True, text=True, timeout=120,
        env={**os.environ, "JAX_PLATFORMS": "cpu"})
    err = proc.stderr.strip()
    assert proc.returncode == 2 and err.startswith("error: ") and "missing keys" in err, err
    assert len(err.splitlines()) == 1, err
    assert not out.exists() and not (tmp_path / "a.gif").exists()


# ---------------------------------------------------------------- evaluate and sweep


def fake_trajectories(records: list[dict], num_steps: int):
    """A Trajectory batch [S] (or [1, S] via reshape by the caller) of hand-made records,
    padded to `num_steps` steps."""
    from jcbf.model import qp
    from jcbf.rollout.scan import Trajectory

    def pad(x, length):
        x = np.asarray(x)
        return np.concatenate([x, np.repeat(x[-1:], length - x.shape[0], axis=0)])

    def one(r):
        t = r["controls"].shape[0]
        status = np.where(r["feasible"], qp.SOLVED, qp.SOLVED + 1).astype(np.int32)
        return Trajectory(
            positions=pad(r["positions"], num_steps + 1).astype(np.float32),
            controls=pad(r["controls"], num_steps).astype(np.float32),
            cbf_params=pad(r["cbf_params"], num_steps).astype(np.float32),
            status=pad(status, num_steps), reached=pad(r["reached"], num_steps + 1),
            rewards=np.zeros((num_steps, r["goals"].shape[0]), np.float32),
            goals=r["goals"].astype(np.float32), starts=r["positions"][0].astype(np.float32),
            obstacles=r["obstacles"].astype(np.float32), length=np.int32(t))

    trajs = [one(r) for r in records]
    return type(trajs[0])(**{f: np.stack([getattr(tr, f) for tr in trajs])
                             for f in trajs[0].__dataclass_fields__})


def line_env_params():
    from jcbf.config import ControllerConfig
    from jcbf.model import env
    from jcbf.scenarios import Scenario, validate_scenario

    scenario = validate_scenario(Scenario(
        name="lines", starts=STARTS, goals=GOALS, obstacles=OBSTACLE,
        agent_radii=np.full(3, RADIUS), obstacle_radii=np.full(1, OBSTACLE_RADIUS),
        max_steps=20, perturb=0.0, obstacle_perturb=0.0, shift=0.0))
    return env.make_env_params(scenario, ControllerConfig())


def test_evaluation_writes_a_viewer_beside_each_rollout(tmp_path):
    from jcbf.evaluate import write_evaluation
    from jcbf.rollout.metrics import METRIC_KEYS

    trajs = fake_trajectories([line_record(t=20), line_record(t=16)], 20)
    per_episode = {k: np.zeros(2, np.float32) for k in METRIC_KEYS}
    write_evaluation(trajs, per_episode, line_env_params(), [3, 4], tmp_path, figures=0,
                     html=True)
    for seed, t in ((3, 20), (4, 16)):
        data = embedded_data((tmp_path / f"episode_{seed:03d}.html").read_text())
        assert data["panels"][0]["label"] == f"seed {seed}"
        assert data["panels"][0]["num_steps"] == t
    write_evaluation(trajs, per_episode, line_env_params(), [5, 6], tmp_path, figures=0)
    assert not (tmp_path / "episode_005.html").exists()


def test_sweep_writes_the_best_rollouts_viewer(tmp_path):
    from jcbf.rollout.metrics import METRIC_KEYS
    from jcbf.sweep import VIEWER_FILE, SweepResult, write_sweep

    traj = fake_trajectories([line_record(t=20)], 20)
    import jax
    traj = jax.tree.map(lambda x: x[None], traj)  # [P = 1, S = 1]
    result = SweepResult(grid=np.array([[1.0, 1.0, 1.5, 1.5]]), seeds=(0,),
                         metrics={k: np.ones((1, 1)) for k in METRIC_KEYS}, trajectories=traj,
                         params=line_env_params(), num_steps=20, compile_s=0.0, run_s=0.0)
    write_sweep(result, tmp_path, scenario_name="lines", zetas=[1.0], etas=[1.5],
                zeta_range=(1.0, 1.0), eta_range=(1.5, 1.5), html=True)
    data = embedded_data((tmp_path / VIEWER_FILE).read_text())
    assert data["panels"][0]["label"] == "fixed CBF zeta 1, eta 1.5"
    assert np.allclose(data["panels"][0]["positions"], np.round(line_record(t=20)["positions"], 4))
