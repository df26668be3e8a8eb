"""Animations of many runs, in parallel processes: what ``cmpc reproduce --animate`` uses.

Each run is drawn by :func:`cmpc.report.animation.animate_run` (one process per run, the
:class:`cmpc.campaigns.pool.LocalPool` the runs themselves use); the files land in one folder as
``<scenario>_<controller>.gif`` / ``.mp4``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

from cmpc.campaigns.pool import map_in_order
from cmpc.report.animation import AnimationInfo, animate_run, frame_times
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.result import SimResult

__all__ = ["animate_many", "animation_stem", "total_frames"]


def animation_stem(result: SimResult) -> str:
    """The file name of a run's animation without suffix: ``"<scenario>_<controller>"``."""
    return f"{result.scenario}_{result.controller}"


def _animate(result: SimResult, scenario: Scenario, base: str, options: dict) -> AnimationInfo:
    return animate_run(result, scenario, base, **options)


def animate_many(
    runs: Sequence[tuple[SimResult, Scenario]],
    folder: str | os.PathLike,
    *,
    workers: int | None = None,
    on_frames: Callable[[int], None] | None = None,
    **options,
) -> list[AnimationInfo]:
    """Animate runs into ``folder``, in parallel processes when ``workers > 1``.

    Parameters
    ----------
    runs : sequence of (SimResult, Scenario)
        Each run with the scenario that produced it.
    folder : path-like
        Where the files go (created if missing).
    workers : int, optional
        Processes (default: one per run, at most the number of cores); 1 draws in this process.
    on_frames : callable, optional
        Called with the number of frames just finished: after every frame when drawing in this
        process, after every animation with its frame count when in parallel.
    **options
        Keyword arguments of :func:`cmpc.report.animation.animate_run` (``formats``, ``fps``,
        ``playback_speed``, ...).

    Returns
    -------
    list of AnimationInfo
        In the order of ``runs``.

    Raises
    ------
    Exception
        The first error of an animation (the others are stopped).
    """
    runs = list(runs)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for key in ("progress", "title"):
        if key in options:
            raise ValueError(f"animate_many sets {key!r} itself; got it in options")
    if workers is None:
        workers = min(len(runs), os.cpu_count() or 1)
    bases = [str(folder / animation_stem(r)) for r, _ in runs]
    if len(set(bases)) != len(bases):
        raise ValueError(f"animate_many: two runs share a scenario and controller: {sorted(bases)}")
    if workers <= 1 or len(runs) <= 1:
        def tick(done: int, total: int) -> None:
            if on_frames is not None:
                on_frames(1)

        return [animate_run(result, scenario, base, progress=tick, **options)
                for (result, scenario), base in zip(runs, bases)]
    def done(i: int, info: AnimationInfo) -> None:
        if on_frames is not None:
            on_frames(info.frames)

    return map_in_order(_animate, [(r, sc, base, options) for (r, sc), base in zip(runs, bases)], workers,
                        preload=("cmpc.report.animation",), key="cmpc-animate", on_done=done)


def total_frames(runs: Sequence[tuple[SimResult, Scenario]], fps: float, playback_speed: float) -> int:
    """Frames :func:`animate_many` draws for ``runs`` at ``fps`` and ``playback_speed``.

    Parameters
    ----------
    runs : sequence of (SimResult, Scenario)
        The runs.
    fps : float
        Playback frame rate [frames/s].
    playback_speed : float
        Simulated seconds per second of playback.
    """
    return sum(int(frame_times(r, fps, playback_speed).size) for r, _ in runs)
