"""Animated rollouts: a GIF (Pillow) or an MP4 (ffmpeg) of a DESIGN-4 rollout record.

Each frame shows, left, the agents as disks of their true radius at one time step (in
their colours; filled red on a step whose QP was infeasible, a thick dark edge on a step
where the agent overlaps another agent or an obstacle: :mod:`jcbf.plot.playback`; the
red disk carries a white cross, which tells it from an agent drawn in red), a
fading trail of their last :data:`~jcbf.plot.playback.TRAIL_STEPS` positions, the
obstacles, starts and goals (:func:`jcbf.plot.layout.draw_layout`) and a clock (step and
seconds = step x dt); right, every agent's CBF-parameter traces
(:func:`jcbf.plot.rollout.draw_param_traces`) with a vertical cursor at the step shown.
Frame k shows step ``k * stride``, plus a final frame at the last step
(:func:`jcbf.plot.playback.frame_steps`).

:class:`RolloutAnimation` draws the frames (one figure, its layout fixed once, so that
every frame has the same world -> pixel map, :meth:`RolloutAnimation.world_to_pixel`);
:func:`animate_rollout` writes them to a file, atomically.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba
from matplotlib.legend_handler import HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.patches import Circle
from PIL import Image

from jcbf.common.errors import InputError
from jcbf.common.files import atomic_write, check_writable
from jcbf.plot.layout import draw_layout, fit_limits, layout_handles
from jcbf.plot.playback import TRAIL_STEPS, frame_steps, infeasible, overlapping
from jcbf.plot.rollout import draw_param_traces, record_arrays
from jcbf.plot.style import INFEASIBLE_COLOR, agent_colors, new_figure

FORMATS = (".gif", ".mp4")
DEFAULT_FPS = 10
FIGSIZE = (10.0, 4.6)  # inches, at style.DPI
OVERLAP_EDGE = "0.1"  # the thick dark edge of an overlapping agent
OVERLAP_WIDTH = 2.5  # points
# A white cross on the red disk of an infeasible step: tells it from a red agent colour.
CROSS = {"marker": "x", "color": "white", "markersize": 5, "markeredgewidth": 1.5}


class RolloutAnimation:
    """The frames of one rollout record (checked: InputError if not a DESIGN-4 record).

    ``steps[k]`` is the time step frame k shows; :meth:`frame` renders it as an RGB
    array, :meth:`world_to_pixel` maps world metres to that array's pixels.
    """

    def __init__(self, record: Mapping[str, np.ndarray], stride: int | None = None,
                 title: str | None = None, figsize: tuple[float, float] = FIGSIZE):
        rec = record_arrays(record)
        self.positions = rec["positions"].astype(float)  # [T+1, N, 2]
        self.num_steps = self.positions.shape[0] - 1
        self.dt = float(rec["dt"])
        self.steps = frame_steps(self.num_steps, stride)
        self.infeasible = infeasible(rec)  # [T+1, N]
        self.overlapping = overlapping(rec)  # [T+1, N]
        n = self.positions.shape[1]
        self.colors = [to_rgba(c) for c in agent_colors(n)]
        radii = rec["agent_radii"].astype(float)
        obstacles = rec["obstacles"].astype(float)
        obstacle_radii = rec["obstacle_radii"].astype(float)
        goals = rec["goals"].astype(float)

        fig = self.fig = new_figure(figsize)
        grid = fig.add_gridspec(2, 2, width_ratios=(1.2, 1.0))
        ax = self.ax = fig.add_subplot(grid[:, 0])
        ax_zeta = fig.add_subplot(grid[0, 1])
        ax_eta = fig.add_subplot(grid[1, 1], sharex=ax_zeta)

        draw_layout(ax, self.positions[0], goals, obstacles, radii, obstacle_radii,
                    labels=False)
        discs = [(c, r) for c, r in zip(obstacles, obstacle_radii, strict=True)]
        discs += [(c, r) for c, r in zip(self.positions[0], radii, strict=True)]
        fit_limits(ax, np.concatenate([self.positions.reshape(-1, 2), goals]), discs, pad=0.3)
        self.trails = []
        self.disks = []
        self.labels = []
        self.crosses = []
        for i in range(n):
            trail = LineCollection([], linewidths=2, zorder=5, capstyle="butt")
            ax.add_collection(trail)
            self.trails.append(trail)
            disk = Circle(self.positions[0, i], radii[i], zorder=6)
            ax.add_patch(disk)
            self.disks.append(disk)
            self.crosses.extend(ax.plot([], [], ls="", zorder=7, **CROSS))
            self.labels.append(ax.text(0, 0, str(i), fontsize=8, fontweight="bold",
                                       color=self.colors[i], zorder=7))
        self.radii = radii
        handles = layout_handles() + [
            (Line2D([], [], marker="o", ms=9, color=INFEASIBLE_COLOR, ls=""),
             Line2D([], [], ls="", **CROSS)),
            Line2D([], [], marker="o", markerfacecolor="white", markeredgecolor=OVERLAP_EDGE,
                   markeredgewidth=OVERLAP_WIDTH, ls=""),
        ]
        names = [h.get_label() for h in handles[:-2]] + ["infeasible QP", "overlapping"]
        fig.legend(handles=handles, labels=names, loc="outside lower center",
                   ncols=len(handles), fontsize=8, handler_map={tuple: HandlerTuple(ndivide=1)})
        self.clock = ax.set_title(" ")
        fig.suptitle(title if title is not None
                     else f"rollout: {n} agents, {self.num_steps} steps")

        draw_param_traces(ax_zeta, ax_eta, rec, self.colors, legend_size=6, lw=1.0)
        ax_eta.set_xlim(0, max(self.num_steps, 1))  # the cursor reaches the last step
        self.cursors = [a.axvline(0, color="0.1", lw=1.0, zorder=10) for a in (ax_zeta, ax_eta)]

        # Lay the figure out once, then freeze it: the world -> pixel map of every frame
        # is the same (the clock's changing text must not move the axes).
        fig.canvas.draw()
        fig.set_layout_engine("none")
        width, height = fig.canvas.get_width_height()
        self.size = (int(width), int(height))

    def __len__(self) -> int:
        return len(self.steps)

    def world_to_pixel(self, xy) -> np.ndarray:
        """World points [..., 2] (metres) -> [..., 2] (column, row) in a frame's pixels
        (row 0 at the top; pixel (c, r) covers [c, c+1) x [r, r+1))."""
        xy = np.asarray(xy, float)
        disp = self.ax.transData.transform(xy.reshape(-1, 2))
        col_row = np.stack([disp[:, 0], self.size[1] - disp[:, 1]], axis=-1)
        return col_row.reshape(xy.shape)

    def draw(self, t: int) -> None:
        """Move every artist to time step `t` (not yet rendered)."""
        t = int(t)
        lo = max(0, t - TRAIL_STEPS)
        for i, (trail, disk, cross, label) in enumerate(
                zip(self.trails, self.disks, self.crosses, self.labels, strict=True)):
            path = self.positions[lo:t + 1, i]
            segments = np.stack([path[:-1], path[1:]], axis=1)
            rgba = np.tile(np.asarray(self.colors[i]), (len(segments), 1))
            # Older segments fade out.
            rgba[:, 3] = np.linspace(0.05, 0.8, len(segments)) if len(segments) else 0
            trail.set_segments(segments)
            trail.set_color(rgba)
            centre = self.positions[t, i]
            disk.set_center(centre)
            bad = bool(self.infeasible[t, i])
            disk.set_facecolor(INFEASIBLE_COLOR if bad else self.colors[i])
            cross.set_data([centre[0]], [centre[1]])
            cross.set_visible(bad)
            if self.overlapping[t, i]:
                disk.set_edgecolor(OVERLAP_EDGE)
                disk.set_linewidth(OVERLAP_WIDTH)
            else:
                disk.set_edgecolor("none")
                disk.set_linewidth(0)
            # Up and right of the disk, as the layout figure's labels.
            label.set_position(centre + 0.9 * self.radii[i])
        self.clock.set_text(f"step {t} / {self.num_steps}    t = {t * self.dt:.2f} s")
        for cursor in self.cursors:
            cursor.set_xdata([t, t])

    def frame(self, k: int) -> np.ndarray:
        """Frame `k` (showing step ``steps[k]``) as an RGB uint8 array [H, W, 3]."""
        self.draw(self.steps[k])
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def frames(self) -> Iterator[np.ndarray]:
        for k in range(len(self.steps)):
            yield self.frame(k)


def _gif_writer(frames: list[np.ndarray], fps: float):
    """A writer of the frames as a looping GIF, in one palette for all frames (drawn from
    every frame, so that the red of an infeasible step is in it; no dithering: flat
    colours, small files, exact agent colours)."""
    sample = np.concatenate([f[::4, ::4] for f in frames], axis=0)
    palette = Image.fromarray(sample).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE)
              for f in frames]
    duration = int(round(1000 / fps))
    return lambda fh: images[0].save(fh, format="GIF", save_all=True,
                                     append_images=images[1:], duration=duration, loop=0)


def _mp4_bytes(frames: list[np.ndarray], fps: float, ffmpeg: str) -> bytes:
    """The frames as H.264 MP4 (yuv420p, even-padded), encoded by ffmpeg."""
    height, width, _ = frames[0].shape
    with tempfile.TemporaryDirectory(prefix="jcbf-anim-") as tmp:
        out = Path(tmp) / "anim.mp4"
        cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{width}x{height}", "-r", f"{fps:g}", "-i", "-",
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264",
               "-pix_fmt", "yuv420p", "-movflags", "+faststart", str(out)]
        proc = subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames),
                              capture_output=True, check=False)
        if proc.returncode != 0 or not out.is_file():
            last = (proc.stderr.decode(errors="replace").strip().splitlines() or ["?"])[-1]
            raise InputError(f"ffmpeg failed to encode the animation: {last}")
        return out.read_bytes()


def animate_rollout(record: Mapping[str, np.ndarray], out_path: str | os.PathLike,
                    stride: int | None = None, fps: float = DEFAULT_FPS,
                    title: str | None = None) -> Path:
    """Write the animation of a rollout record (DESIGN 4) to `out_path` (.gif, or .mp4
    where ffmpeg is installed) atomically and return the path.

    Frame k shows step ``k * stride`` (default :func:`~jcbf.plot.playback.default_stride`,
    about 60 frames), and a last frame the final step; `fps` frames per second.
    """
    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in FORMATS:
        raise InputError(f"animation '{out_path}' must end in .gif or .mp4")
    if not fps > 0:
        raise InputError.for_field("fps", f"must be > 0, got {fps!r}")
    ffmpeg = None
    if suffix == ".mp4":
        ffmpeg = shutil.which("ffmpeg")
        if ffmpeg is None:
            raise InputError(f"cannot write '{out_path}': ffmpeg is not installed "
                             "(apt-get install ffmpeg), write a .gif instead")
    anim = RolloutAnimation(record, stride=stride, title=title)
    check_writable(out_path, "animation")
    frames = list(anim.frames())
    if suffix == ".gif":
        write = _gif_writer(frames, fps)
    else:
        data = _mp4_bytes(frames, fps, ffmpeg)
        write = lambda fh: fh.write(data)
    return atomic_write(out_path, write, "animation")
