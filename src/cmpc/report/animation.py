"""Animations of closed-loop runs: the car, its plans as they are made, the road, patches, obstacles.

:func:`animate_run` draws one run frame by frame and writes a GIF (through Pillow) and, when
``ffmpeg`` is on the PATH, an MP4 (H.264, raw frames piped to ``ffmpeg``). Both come from one
rendering pass.

Each frame has two panels in the global x-y frame: the whole road (left) and a close-up that
follows the car (right). Drawn: the friction patches and road edges (:func:`cmpc.report.figures.draw_road`),
the car's body (a rectangle from ``b`` behind to ``a`` ahead of the CG, the body ``width`` wide, at
the heading ``psi(s) + dpsi``) with its front wheels at the applied steer, the closed-loop path
so far (green), the nominal plan (blue) and the contingency plans (red/orange) of the latest kept
plan snapshot (``SimResult.plans``, every ``SimConfig.plan_every``-th control step, their
``(s, e)`` nodes mapped to x-y by the path), obstacles given as :class:`BoxObstacle` (or anything
with an ``outline_at(t)`` method), and a label with the time, speed, progress and friction.

Speed: the static part of the overview (road, patches, legend, titles) is drawn once and copied
back every frame (blitting); only the moving artists are drawn per frame. The close-up moves
with the car, so its few artists are redrawn each frame, without axis ticks.

Data in: a :class:`~cmpc.sim.result.SimResult` and its :class:`~cmpc.scenarios.scenario.Scenario`.
Nothing global is touched (no ``pyplot``), as in :mod:`cmpc.report.canvas`.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties, findfont
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon
from PIL import Image, ImageDraw, ImageFont

from cmpc.checks import check_real
from cmpc.report.canvas import CLOSED_LOOP, NOMINAL, contingency_colors
from cmpc.report.figures import draw_road
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.result import SimResult

__all__ = [
    "ANIMATION_FORMATS",
    "AnimationError",
    "AnimationInfo",
    "BoxObstacle",
    "animate_run",
    "ffmpeg_path",
    "frame_times",
    "check_frame_count",
    "MIN_FPS",
    "MAX_FRAMES",
]

ANIMATION_FORMATS = ("gif", "mp4")
DEFAULT_FPS = 20.0  # [frames/s] of playback
MAX_GIF_FPS = 50.0  # [frames/s]: GIF delays are whole 1/100 s; browsers slow delays < 2/100 s down
MIN_FPS = 0.1  # [frames/s]: a GIF delay is at most 655.35 s; 10 s a frame is slow enough for any use
MAX_FRAMES = 20_000  # frames of one run's animation (1000 s of playback at 20 frames/s)
FRAME_SIZE = (9.6, 5.4)  # [in]; at FRAME_DPI 960 x 540 pixels (even, as H.264 in yuv420p needs)
FRAME_DPI = 100
CLOSE_UP_HALF_WIDTH = 9.0  # [m]: the close-up shows 18 m x 18 m around the car
CAR_COLOR = "#222222"
OBSTACLE_COLOR = "#7f3f98"
NODE_STRIDE = 5  # mark every 5th plan node, as the road figures do


class AnimationError(RuntimeError):
    """An animation could not be written (``ffmpeg`` missing or failing, a bad output path)."""


def ffmpeg_path() -> str | None:
    """The ``ffmpeg`` executable on the PATH, or None when it is absent (no MP4 then)."""
    return shutil.which("ffmpeg")


@dataclass(frozen=True)
class BoxObstacle:
    """A rectangular obstacle in the global frame, static or moving.

    Parameters
    ----------
    length, width : float
        Size [m], > 0.
    x, y, psi : sequence of float
        Centre [m] and heading [rad] at the times ``t``; one value each for a static obstacle.
    t : sequence of float
        Times [s] of the poses, increasing; empty for a static obstacle. Between them the pose is
        interpolated linearly; before the first and after the last it is held.
    label : str
        A name for the legend.
    """

    length: float
    width: float
    x: Sequence[float]
    y: Sequence[float]
    psi: Sequence[float]
    t: Sequence[float] = ()
    label: str = "obstacle"

    def __post_init__(self) -> None:
        check_real("BoxObstacle", "length", self.length, gt=0, unit="m")
        check_real("BoxObstacle", "width", self.width, gt=0, unit="m")
        arrays = {k: np.atleast_1d(np.asarray(getattr(self, k), dtype=float)) for k in ("x", "y", "psi", "t")}
        n = arrays["x"].size
        for k in ("x", "y", "psi"):
            if arrays[k].ndim != 1 or arrays[k].size != n or n == 0 or not np.all(np.isfinite(arrays[k])):
                raise ValueError(f"BoxObstacle.{k} must be {max(n, 1)} finite value(s) like x, got {getattr(self, k)!r}")
        t = arrays["t"] if np.size(self.t) else np.zeros(0)
        if n > 1 and (t.size != n or not np.all(np.diff(t) > 0)):
            raise ValueError(f"BoxObstacle.t must give {n} increasing times for {n} poses, got {self.t!r}")
        for k in ("x", "y", "psi"):
            object.__setattr__(self, k, arrays[k])
        object.__setattr__(self, "t", t)

    def outline_at(self, t: float) -> np.ndarray:
        """Corners (5, 2) of the box at time ``t`` [s], closed (global x-y [m])."""
        if self.x.size == 1:
            x, y, psi = float(self.x[0]), float(self.y[0]), float(self.psi[0])
        else:
            x, y, psi = (float(np.interp(t, self.t, v)) for v in (self.x, self.y, self.psi))
        return _box(x, y, psi, self.length / 2, self.length / 2, self.width / 2)


@dataclass(frozen=True)
class AnimationInfo:
    """What :func:`animate_run` wrote.

    Attributes
    ----------
    files : dict of str to Path
        Format (``"gif"``, ``"mp4"``) -> file written.
    frames : int
        Frames in each file.
    fps : float
        Playback frame rate [frames/s].
    frame_dt : float
        Simulated time between frames [s] (``playback_speed / fps``).
    render_s : float
        Wall time of drawing and encoding all frames [s].
    size : (int, int)
        Frame width and height [pixels].
    """

    files: dict[str, FilePath]
    frames: int
    fps: float
    frame_dt: float
    render_s: float
    size: tuple[int, int]

    @property
    def frames_per_s(self) -> float:
        """Frames drawn and encoded per second of wall time."""
        return self.frames / self.render_s if self.render_s > 0 else math.inf


def frame_times(result: SimResult, fps: float = DEFAULT_FPS, playback_speed: float = 1.0) -> np.ndarray:
    """Simulated times [s] of the frames: every ``playback_speed / fps`` s, the last sample included.

    Parameters
    ----------
    result : SimResult
        The run (its plant time ``t``).
    fps : float
        Playback frame rate [frames/s], in ``[0.1, 50]`` (:data:`MIN_FPS`, :data:`MAX_GIF_FPS`).
    playback_speed : float
        Simulated seconds per second of playback (1: real time), > 0.

    Returns
    -------
    ndarray, shape (F,)
        Increasing times from the first to the last sample, ``2 <= F <= MAX_FRAMES + 1``.

    Raises
    ------
    ValueError
        For a rate or speed out of range, or a run that would need more than :data:`MAX_FRAMES`
        frames at them.
    """
    check_real("frame_times", "fps", fps, ge=MIN_FPS, le=MAX_GIF_FPS, unit="frames/s")
    check_real("frame_times", "playback_speed", playback_speed, gt=0)
    t0, t1 = float(result.t[0]), float(result.t[-1])
    dt = playback_speed / fps
    n = max(2, check_frame_count(t1 - t0, fps, playback_speed))
    times = t0 + dt * np.arange(n)
    times = times[times <= t1 + 1e-9]
    if times[-1] < t1 - 1e-9 or times.size < 2:
        times = np.append(times, t1)
    return times


def check_frame_count(duration: float, fps: float, playback_speed: float) -> int:
    """The frames an animation of ``duration`` simulated seconds takes, or a ValueError where it
    is more than :data:`MAX_FRAMES` (a frame is a rendered 960 x 540 image).

    Parameters
    ----------
    duration : float
        Simulated time to animate [s].
    fps, playback_speed : float
        As in :func:`frame_times`.
    """
    n = int(math.floor(duration / (playback_speed / fps) + 1e-9)) + 1  # a frame every playback_speed / fps s
    if n > MAX_FRAMES:
        raise ValueError(
            f"an animation of {duration:g} s at {fps:g} frames/s and {playback_speed:g} x real time needs "
            f"{n} frames, more than {MAX_FRAMES}: raise the playback speed or lower the frame rate")
    return n


def _box(x: float, y: float, psi: float, ahead: float, behind: float, half_width: float) -> np.ndarray:
    """Corners (5, 2), closed, of a rectangle ``behind..ahead`` along ``psi`` and ``+-half_width`` across."""
    c, s = math.cos(psi), math.sin(psi)
    body = np.array([[ahead, half_width], [-behind, half_width], [-behind, -half_width], [ahead, -half_width]])
    pts = np.column_stack([x + c * body[:, 0] - s * body[:, 1], y + s * body[:, 0] + c * body[:, 1]])
    return np.vstack([pts, pts[:1]])


class _Frames:
    """Draws the frames of one run: the figure, its static background and the moving artists."""

    def __init__(self, result: SimResult, scenario: Scenario, obstacles: Sequence, title: str):
        self.result, self.scenario, self.obstacles = result, scenario, list(obstacles)
        path = scenario.road.path
        st = result.state
        self.x, self.y, self.psi = path.to_global(st[:, 0], st[:, 1], st[:, 2])
        self.snaps = [p for p in result.plans if p.plans]
        self.snap_t = np.array([p.t for p in self.snaps])
        # Every snapshot's plans in x-y, once: (nodes, 2) per plan.
        self.snap_xy = [[np.column_stack(path.to_global(pl.s, pl.x[:, 3])) for pl in p.plans] for p in self.snaps]
        n_cont = max((len(p.plans) - 1 for p in self.snaps), default=0)
        self.colors = [NOMINAL] + contingency_colors(max(n_cont, 1))[:max(n_cont, 1)]

        fig = Figure(figsize=FRAME_SIZE, dpi=FRAME_DPI)
        self.canvas = FigureCanvasAgg(fig)
        self.fig = fig
        over = fig.add_axes((0.07, 0.16, 0.47, 0.72))
        close = fig.add_axes((0.60, 0.16, 0.37, 0.72))
        self.axes = (over, close)
        s_hi = max(path.length, float(np.max(st[:, 0])))
        handles = draw_road(over, scenario, 0.0, s_hi)
        # The overview holds the road and the closed loop (plans past them are clipped), as a square.
        lo = np.array([np.min(self.x), np.min(self.y)])
        hi = np.array([np.max(self.x), np.max(self.y)])
        for ln in over.get_lines():
            xy = ln.get_xydata()
            lo, hi = np.minimum(lo, xy.min(axis=0)), np.maximum(hi, xy.max(axis=0))
        mid, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2 + 3.0
        over.set_xlim(mid[0] - half, mid[0] + half)
        over.set_ylim(mid[1] - half, mid[1] + half)
        over.set_aspect("equal", adjustable="box")
        over.set_xlabel("x [m]")
        over.set_ylabel("y [m]")
        over.grid(True, alpha=0.25)
        over.set_title(title, fontsize=10, fontweight="bold")
        # The close-up: the road again (its artists are redrawn every frame), no ticks.
        draw_road(close, scenario, 0.0, s_hi)
        self.close_road = list(close.get_children())  # before the moving artists are added
        close.set_xticks([])
        close.set_yticks([])
        close.set_aspect("equal", adjustable="box")
        close.set_title(f"close-up, {2 * CLOSE_UP_HALF_WIDTH:g} m across, following the car", fontsize=10)
        handles += [Line2D([], [], color=CLOSED_LOOP, lw=2.0, label="closed loop (CG)"),
                    Line2D([], [], color=NOMINAL, marker="o", ms=3, lw=1.2, label="nominal plan")]
        for k in range(n_cont):
            handles.append(Line2D([], [], color=self.colors[k + 1], marker="o", mfc="none", ms=3, lw=1.2,
                                  label="contingency plan" if n_cont == 1 else f"contingency {k + 1}"))
        handles.append(Polygon(np.zeros((3, 2)), facecolor=CAR_COLOR, label="car body"))
        if self.obstacles:
            handles.append(Polygon(np.zeros((3, 2)), facecolor=OBSTACLE_COLOR, alpha=0.7, label="obstacle"))
        fig.legend(handles=handles, loc="lower center", ncol=math.ceil(len(handles) / 2), fontsize=8,
                   frameon=False, bbox_to_anchor=(0.5, 0.0))

        self.layers = []  # per panel: the artists drawn every frame
        for ax in self.axes:
            layer = {
                "trail": ax.plot([], [], color=CLOSED_LOOP, lw=2.0, zorder=5)[0],
                "plans": [ax.plot([], [], "-", color=c, lw=1.2, alpha=0.8, zorder=4 if j == 0 else 3)[0]
                          for j, c in enumerate(self.colors)],
                "nodes": [ax.plot([], [], "o", color=c, ms=3, mfc=c if j == 0 else "none", zorder=4 if j == 0 else 3)[0]
                          for j, c in enumerate(self.colors)],
                "car": ax.add_patch(Polygon(np.zeros((5, 2)), closed=True, facecolor=CAR_COLOR, edgecolor="white",
                                            lw=0.6, zorder=7)),
                "wheels": ax.plot([], [], "-", color="#e8b000", lw=2.0, solid_capstyle="butt", zorder=8)[0],
                "obstacles": [ax.add_patch(Polygon(np.zeros((5, 2)), closed=True, facecolor=OBSTACLE_COLOR,
                                                   edgecolor="black", lw=0.6, alpha=0.7, zorder=6))
                              for _ in self.obstacles],
            }
            self.layers.append(layer)
        # The label is drawn with Pillow into a white strip at the top: matplotlib's text layout
        # cost ~20 ms a frame (960 x 540, Agg), Pillow's well under 1 ms.
        self.font = ImageFont.truetype(findfont(FontProperties(family="monospace")), size=round(10 * FRAME_DPI / 72))
        self.label_rows = (0, round(0.08 * FRAME_SIZE[1] * FRAME_DPI))
        for layer in self.layers:
            for a in [layer["trail"], layer["car"], layer["wheels"], *layer["plans"], *layer["nodes"], *layer["obstacles"]]:
                a.set_animated(True)
        # Everything the close-up shows is redrawn each frame; the overview only its moving part.
        self.close_road = [a for a in self.close_road if isinstance(a, (Line2D, Polygon))]
        for a in self.close_road:
            a.set_animated(True)
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(fig.bbox)
        w, h = self.canvas.get_width_height()
        self.size = (int(w), int(h))

    def _snapshot_at(self, t: float) -> int | None:
        if not self.snaps:
            return None
        i = int(np.searchsorted(self.snap_t, t + 1e-9, side="right")) - 1
        return i if i >= 0 else None

    def draw(self, t: float) -> np.ndarray:
        """The frame at time ``t`` [s] as an RGB array (H, W, 3) (a copy)."""
        r, veh = self.result, self.scenario.vehicle
        i = min(int(np.searchsorted(r.t, t - 1e-9)), r.t.size - 1)
        x, y, psi = float(self.x[i]), float(self.y[i]), float(self.psi[i])
        body = _box(x, y, psi, veh.a, veh.b, veh.width / 2)
        c, s = math.cos(psi), math.sin(psi)
        steer = psi + float(r.delta[i])
        half_wheel = 0.33  # [m], half a wheel's diameter (a drawing size, not a vehicle parameter)
        half_track = veh.width / 2 - 0.25  # [m], wheel centres 0.25 m inside the body's sides
        wheels = []
        for side in (1.0, -1.0):
            cx = x + c * veh.a - s * side * half_track
            cy = y + s * veh.a + c * side * half_track
            wheels += [(cx - half_wheel * math.cos(steer), cy - half_wheel * math.sin(steer)),
                       (cx + half_wheel * math.cos(steer), cy + half_wheel * math.sin(steer)), (np.nan, np.nan)]
        wheels = np.array(wheels)
        k = self._snapshot_at(t)
        stride = max(1, i // 600)  # at most ~600 trail points
        trail_x, trail_y = self.x[:i + 1:stride], self.y[:i + 1:stride]
        self.canvas.restore_region(self.background)
        close = self.axes[1]
        close.set_xlim(x - CLOSE_UP_HALF_WIDTH, x + CLOSE_UP_HALF_WIDTH)
        close.set_ylim(y - CLOSE_UP_HALF_WIDTH, y + CLOSE_UP_HALF_WIDTH)
        for a in self.close_road:
            close.draw_artist(a)
        for ax, layer in zip(self.axes, self.layers):
            layer["trail"].set_data(np.append(trail_x, x), np.append(trail_y, y))
            for j, (line, nodes) in enumerate(zip(layer["plans"], layer["nodes"])):
                if k is not None and j < len(self.snap_xy[k]):
                    xy = self.snap_xy[k][j]
                    line.set_data(xy[:, 0], xy[:, 1])
                    nodes.set_data(xy[NODE_STRIDE::NODE_STRIDE, 0], xy[NODE_STRIDE::NODE_STRIDE, 1])
                else:
                    line.set_data([], [])
                    nodes.set_data([], [])
            layer["car"].set_xy(body)
            layer["wheels"].set_data(wheels[:, 0], wheels[:, 1])
            for patch, obstacle in zip(layer["obstacles"], self.obstacles):
                patch.set_xy(np.asarray(obstacle.outline_at(t), dtype=float))
            for a in [*layer["obstacles"], layer["trail"], *layer["plans"][::-1], *layer["nodes"][::-1],
                      layer["car"], layer["wheels"]]:
                ax.draw_artist(a)
        mu_f = float(r.mu_front[i]) if r.mu_front.size > i else math.nan
        plan_note = f"   plans of t = {self.snaps[k].t:5.2f} s" if k is not None else "   no plans kept"
        text = (f"t = {float(r.t[i]):5.2f} s   u_x = {float(r.state[i, 3]):4.1f} m/s   "
                f"s = {float(r.state[i, 0]):6.1f} m   e = {float(r.state[i, 1]):+5.2f} m   "
                f"\u03bc front = {mu_f:.2f}{plan_note}")
        rgb = np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()
        top, bottom = self.label_rows
        strip = Image.new("RGB", (rgb.shape[1], bottom - top), "white")
        ImageDraw.Draw(strip).text((rgb.shape[1] / 2, (bottom - top) / 2), text, fill="black", font=self.font, anchor="mm")
        rgb[top:bottom] = np.asarray(strip)
        return rgb


class _GifWriter:
    """Collects frames as palette images with one shared palette, then writes the GIF (Pillow).

    Each frame after the first keeps only the pixels that changed; the others take the 256th
    palette index, transparent over the frame before (disposal 1). The close-up moves every
    frame, so the box Pillow crops each frame to spans both panels anyway; the transparent runs
    are what LZW compresses away: the iced turn's GIF shrank from 10.6 MB to 3.1 MB and decodes to
    the same pixels. (Pillow 13's ``optimize`` does the same, on a copy of every frame, and
    Pillow 9.3's does not.)
    """

    TRANSPARENT = 255

    def __init__(self, fps: float, palette_source: np.ndarray):
        self.delay_ms = 10 * max(2, round(100.0 / fps))  # GIF delays are whole 1/100 s
        self.frames: list[Image.Image] = []
        self.previous: np.ndarray | None = None
        # One palette for every frame (no colour flicker), from frames that show every colour;
        # 255 colours leave the last index free for the transparent pixels.
        self.palette = Image.fromarray(palette_source).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
        colours = self.palette.getpalette()[:3 * 255]
        self.palette_bytes = colours + [0] * (3 * 256 - len(colours))

    def add(self, rgb: np.ndarray) -> None:
        index = np.asarray(Image.fromarray(rgb).quantize(palette=self.palette, dither=Image.Dither.NONE))
        changed = index if self.previous is None else np.where(index == self.previous, self.TRANSPARENT, index)
        self.previous = index
        frame = Image.fromarray(changed.astype(np.uint8), mode="P")
        frame.putpalette(self.palette_bytes)
        self.frames.append(frame)

    def write(self, path: FilePath) -> None:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        self.frames[0].save(tmp, format="GIF", save_all=True, append_images=self.frames[1:], duration=self.delay_ms,
                            loop=0, optimize=False, disposal=1, transparency=self.TRANSPARENT)
        os.replace(tmp, path)


class _Mp4Writer:
    """Pipes raw RGB frames to ``ffmpeg`` (H.264, yuv420p, fast start for the browser)."""

    def __init__(self, exe: str, path: FilePath, size: tuple[int, int], fps: float):
        self.path = path
        self.tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.mp4")
        w, h = size
        cmd = [exe, "-nostdin", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-", "-an", "-c:v", "libx264", "-preset", "veryfast",
               "-pix_fmt", "yuv420p", "-movflags", "+faststart", str(self.tmp)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def add(self, rgb: np.ndarray) -> None:
        try:
            self.proc.stdin.write(rgb.tobytes())
        except BrokenPipeError:
            self.close()  # raises with ffmpeg's message when it failed
            raise AnimationError(f"ffmpeg stopped reading frames for {self.path}") from None

    def close(self) -> None:
        if self.proc.stdin and not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        err = self.proc.stderr.read().decode(errors="replace").strip() if self.proc.stderr else ""
        if self.proc.wait() != 0:
            self.tmp.unlink(missing_ok=True)
            raise AnimationError(f"ffmpeg failed writing {self.path} (exit {self.proc.returncode}): {err[-500:]}")
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        self.proc.kill()
        self.proc.wait()
        self.tmp.unlink(missing_ok=True)


def animate_run(
    result: SimResult,
    scenario: Scenario,
    out: str | os.PathLike,
    *,
    formats: Sequence[str] | None = None,
    fps: float = DEFAULT_FPS,
    playback_speed: float = 1.0,
    obstacles: Sequence = (),
    title: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> AnimationInfo:
    """Write the animation of one run as ``<out>.gif`` and, with ffmpeg, ``<out>.mp4``.

    Parameters
    ----------
    result : SimResult
        The run (plant states, applied steer, kept plan snapshots).
    scenario : Scenario
        The scenario that produced it (road, surface, vehicle).
    out : path-like
        The files' path without suffix (a ``.gif`` or ``.mp4`` suffix is dropped); its folder
        must exist.
    formats : sequence of str, optional
        Of :data:`ANIMATION_FORMATS`. Default: GIF, and MP4 when :func:`ffmpeg_path` finds ffmpeg.
        Asking for MP4 without ffmpeg raises :class:`AnimationError`.
    fps : float
        Playback frame rate [frames/s], in ``(0, 50]`` (default 20).
    playback_speed : float
        Simulated seconds per second of playback (default 1: real time).
    obstacles : sequence
        Objects with ``outline_at(t) -> ndarray (M, 2)`` (global x-y [m]), e.g. :class:`BoxObstacle`.
    title : str, optional
        Title of the overview panel (default ``"<scenario>/<controller>"``).
    progress : callable, optional
        Called as ``progress(done, total)`` after each frame.

    Returns
    -------
    AnimationInfo
    """
    if not isinstance(result, SimResult):
        raise ValueError(f"animate_run takes one SimResult, got {type(result).__name__}")
    if not isinstance(scenario, Scenario):
        raise ValueError(f"animate_run needs the run's Scenario, got {type(scenario).__name__}")
    for i, ob in enumerate(obstacles):
        if not callable(getattr(ob, "outline_at", None)):
            raise ValueError(f"obstacles[{i}] must have an outline_at(t) method, got {type(ob).__name__}")
    exe = ffmpeg_path()
    if formats is None:
        formats = ("gif", "mp4") if exe else ("gif",)
    formats = tuple(dict.fromkeys(str(f).lower() for f in formats))
    bad = [f for f in formats if f not in ANIMATION_FORMATS]
    if bad or not formats:
        raise ValueError(f"animation formats must be some of {ANIMATION_FORMATS}, got {bad or list(formats)}")
    if "mp4" in formats and exe is None:
        raise AnimationError("MP4 needs ffmpeg, which is not on the PATH (Debian: apt-get install ffmpeg); "
                             "GIF needs only Pillow")
    base = FilePath(out)
    if base.suffix.lower() in (".gif", ".mp4"):
        base = base.with_suffix("")
    if not base.parent.is_dir():
        raise AnimationError(f"folder {base.parent} does not exist")
    times = frame_times(result, fps, playback_speed)
    start = time.perf_counter()
    frames = _Frames(result, scenario, obstacles, title or f"{result.scenario}/{result.controller}")
    files = {f: base.with_name(base.name + "." + f) for f in formats}
    gif = None
    if "gif" in formats:  # its palette from the first, middle and last frames: all the colours a run shows
        gif = _GifWriter(fps, np.vstack([frames.draw(float(t)) for t in times[[0, times.size // 2, -1]]]))
    mp4 = _Mp4Writer(exe, files["mp4"], frames.size, fps) if "mp4" in formats else None
    try:
        for n, t in enumerate(times, start=1):
            rgb = frames.draw(float(t))
            if gif is not None:
                gif.add(rgb)
            if mp4 is not None:
                mp4.add(rgb)
            if progress is not None:
                progress(n, times.size)
        if gif is not None:
            gif.write(files["gif"])
        if mp4 is not None:
            mp4.close()
            mp4 = None
    finally:
        if mp4 is not None:
            mp4.abort()
    return AnimationInfo(files=files, frames=int(times.size), fps=float(fps), frame_dt=float(playback_speed / fps),
                         render_s=time.perf_counter() - start, size=frames.size)
