"""What the ``cmpc`` commands share: exit codes, the one-line usage error, output folders,
scenario loading, the metrics table, animations and the run figures."""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "UsageError"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class UsageError(Exception):
    """Bad input on the command line or in a file it names."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        raise UsageError(f"{self.prog}: {message} (see --help)")


def _progress(total: float, desc: str, unit: str = "run"):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, leave=False)


def _parse_override(text: str) -> tuple[tuple, object]:
    """``"controller.longitudinal=false"`` -> ``(("controller", "longitudinal"), False)``.

    The key is a key path as in sweep files, the value a TOML value.
    """
    import tomllib

    from cmpc.campaigns.sweep.paths import parse_path

    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key or not value:
        raise UsageError(f"--set needs KEY=VALUE (e.g. controller.longitudinal=false), got {text!r}")
    try:
        path = parse_path(key)
    except ValueError as exc:
        raise UsageError(f"--set {text}: {exc}") from None
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        raise UsageError(f"--set {text}: {value!r} is not a TOML value (a number, true/false, "
                         "a quoted string or an array)") from None
    return path, parsed


def _with_overrides(name_or_path: str, overrides) -> object:
    """The TOML scenario ``name_or_path`` with each ``KEY=VALUE`` of ``--set`` applied, checked whole."""
    from cmpc.campaigns.sweep.paths import apply_path
    from cmpc.scenarios import ScenarioError, builtin_names, builtin_text, from_dict
    from cmpc.scenarios.commonroad import is_commonroad_file
    from cmpc.scenarios.document import Doc, FileProblem, parse_toml, read_text

    if is_commonroad_file(name_or_path):
        raise UsageError(f"{name_or_path}: --set changes TOML scenarios; convert the CommonRoad file "
                         "first (cmpc convert)")
    if name_or_path in builtin_names():
        text = builtin_text(name_or_path)
    else:
        path = Path(name_or_path)
        if not path.exists():
            from cmpc.scenarios import load

            try:
                load(name_or_path)  # the loader's message (a close built-in name, or no such file)
            except ScenarioError as exc:
                raise UsageError(str(exc)) from None
        try:
            text = read_text(path, "scenario file")
        except FileProblem as exc:
            raise UsageError(str(exc)) from None
    try:
        doc = parse_toml(Doc(str(name_or_path)), text.removeprefix("\ufeff"))
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    for item in overrides:
        key_path, value = _parse_override(item)
        try:
            apply_path(doc, key_path, value)
        except ValueError as exc:
            raise UsageError(f"--set {item}: {exc}") from None
    label = f"{name_or_path} (with --set {', '.join(overrides)})"
    try:
        return from_dict(doc, source=label)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


def _load_scenario(name_or_path: str, *, overrides=(), **commonroad):
    """A scenario by name or file; a CommonRoad file with the ``read_commonroad`` keywords given.

    ``overrides`` are ``--set KEY=VALUE`` items applied to a TOML scenario's document. Warnings
    of the import (dynamic obstacles not used) go to stderr as one line each.
    """
    if overrides:
        return _with_overrides(name_or_path, overrides)
    import warnings

    from cmpc.scenarios import ScenarioError, load

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if commonroad:
                from cmpc.scenarios.commonroad import read_commonroad

                scenario = read_commonroad(name_or_path, **commonroad)
            else:
                scenario = load(name_or_path)
        except (ScenarioError, ImportError) as exc:
            raise UsageError(str(exc)) from None
    for w in caught:
        if issubclass(w.category, UserWarning) and type(w.message).__name__ == "DynamicObstaclesNotUsed":
            print(f"warning: {w.message}", file=sys.stderr)
    return scenario


def _commonroad_metrics(scenario) -> dict:
    """What metrics.json says of a scenario read from CommonRoad (empty otherwise)."""
    cr = scenario.commonroad
    if cr is None:
        return {}
    keys = ("scenario_id", "planning_problem_id", "source", "lanelets", "static_obstacles",
            "static_obstacles_off_route", "dynamic_obstacles_not_used", "fit_max_error_m")
    return {"commonroad": {k: getattr(cr, k) for k in keys}}


def _open_output(out: Path, force: bool):
    from cmpc.files import OutputExistsError, atomic_output_dir

    try:
        return atomic_output_dir(out, force=force)
    except OutputExistsError as exc:
        raise UsageError(str(exc)) from None


def _check_output_free(out: Path, force: bool) -> None:
    """Fail before any work if the output folder exists and --force is not given, if it is the
    current folder or holds it (--force would replace it), or if it cannot be made."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out} exists and is not a folder")
    here, target = Path.cwd().resolve(), out.resolve()
    if target == here or target in here.parents:
        raise UsageError(f"--out {out} is the current folder or holds it; name a folder of its own")
    if out.exists() and any(out.iterdir()) and not force:
        raise UsageError(f"{out} already exists; pass --force to replace it")
    _check_parent_writable(out)


def _check_parent_writable(out: Path) -> None:
    """Fail unless the nearest existing folder above ``out`` is a writable folder (so that the
    output can be made there once the work is done)."""
    parent = out.resolve().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{parent} is a file: cannot make {out} below it")
    try:  # what the output's writing does there (a temporary sibling), tried before the work
        os.rmdir(tempfile.mkdtemp(prefix=".cmpc-check-", dir=parent))
    except OSError as err:
        raise UsageError(f"cannot write in {parent} (for {out}): {err.strerror or err}") from None


def _check_output_file_free(out: Path, force: bool, what: str = "--out") -> None:
    """Fail before any work if the output file exists (without --force), is a folder, or its
    folder does not exist or cannot be written."""
    if out.is_dir():
        raise UsageError(f"{what} {out} is a folder; name a file")
    if out.exists() and not force:
        raise UsageError(f"{out} already exists; pass --force to replace it")
    if not out.parent.is_dir():
        raise UsageError(f"{out.parent} is not a folder (for {what})")
    _check_parent_writable(out)


def _metrics_table(runs: dict) -> str:
    head = f"{'run':<18} {'done':>5} {'edge+ m':>8} {'max|e| m':>9} {'min e m':>8} {'fail':>5} {'step p50 ms':>12}"
    lines = [head, "-" * len(head)]
    for key, m in runs.items():
        lines.append(
            f"{key:<18} {str(m['completed']):>5} {m['max_edge_excess_m']:>8.3f} {m['max_abs_e_m']:>9.3f} "
            f"{m['min_e_m']:>8.3f} {m['solver_failures']:>5d} {m['step_ms']['p50']:>12.2f}"
        )
    return "\n".join(lines)


def _check_animate_args(args) -> None:
    """``--fps`` and ``--playback-speed`` only with ``--animate``, and in range."""
    if not args.animate:
        for flag, value in (("--fps", args.fps), ("--playback-speed", args.playback_speed)):
            if value is not None:
                raise UsageError(f"{flag} sets the animation; add --animate")
        return
    from cmpc.report.animation import DEFAULT_FPS, MAX_GIF_FPS, MIN_FPS

    if args.fps is None:
        args.fps = DEFAULT_FPS
    if args.playback_speed is None:
        args.playback_speed = 1.0
    if not MIN_FPS <= args.fps <= MAX_GIF_FPS:
        raise UsageError(f"--fps must be in [{MIN_FPS:g}, {MAX_GIF_FPS:g}] frames/s, got {args.fps:g}")
    if not (math.isfinite(args.playback_speed) and args.playback_speed > 0):
        raise UsageError(f"--playback-speed must be a finite number > 0, got {args.playback_speed:g}")


def _write_animations(out: Path, runs: list, args, final: Path) -> dict[str, dict]:
    """Animate ``runs`` (pairs of result and scenario) into ``out/animations``; the report's entries.

    ``final`` is the output folder ``out`` becomes (``out`` is its temporary sibling until then).

    A frame progress bar runs on stderr when it is a terminal; without ffmpeg a one-line note says
    that only GIFs were written.
    """
    from tqdm import tqdm

    from cmpc.campaigns.animate import animate_many, total_frames
    from cmpc.campaigns.reproduce import run_key
    from cmpc.report.animation import ffmpeg_path

    if ffmpeg_path() is None:
        print("note: ffmpeg is not on the PATH, so the animations are GIF only (Debian: apt-get install ffmpeg)",
              file=sys.stderr)
    total = total_frames(runs, args.fps, args.playback_speed)
    bar = tqdm(total=total, desc="animation frames", unit="frame", file=sys.stderr, dynamic_ncols=True,
               leave=False, disable=not sys.stderr.isatty())
    t0 = time.perf_counter()
    try:
        infos = animate_many(runs, out / "animations", workers=getattr(args, "jobs", 1),
                             on_frames=bar.update, fps=args.fps, playback_speed=args.playback_speed)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    entries = {}
    for (result, _), info in zip(runs, infos):
        files = {fmt: path.relative_to(out).as_posix() for fmt, path in info.files.items()}
        caption = (f"{info.frames} frames at {info.fps:g} frames/s, one every {info.frame_dt:g} s of the run "
                   f"({'real time' if args.playback_speed == 1 else f'{args.playback_speed:g} x real time'}).")
        entries[run_key(result.scenario, result.controller)] = {**files, "caption": caption}
    n = sum(i.frames for i in infos)
    print(f"animations: {len(infos)} ({n} frames) in {wall:.1f} s ({n / wall:.0f} frames/s), "
          f"{final / 'animations'}", file=sys.stderr)
    return entries


def _write_run_figures(out: Path, results, scenario, prefix: str) -> dict[str, str]:
    from cmpc.report import figures as plots
    from cmpc.report import longitudinal
    from cmpc.report.estimation import estimation_figure

    figs = {}
    name = f"{prefix}_runs.png"
    plots.save(plots.road_figure(results, scenario), out / name)
    figs[name] = f"{scenario.name}: closed-loop paths (green), nominal (blue) and contingency (red) horizons"
    name = f"{prefix}_timeseries.png"
    plots.save(plots.timeseries_figure(results, [r.controller.upper() for r in results], scenario), out / name)
    figs[name] = f"{scenario.name}: steer, lateral error, slacks and friction under the front axle along the path"
    for r in results:
        if r.mu_estimate.size:
            name = f"{prefix}_{r.controller}_friction_estimate.png" if len(results) > 1 else f"{prefix}_friction_estimate.png"
            plots.save(estimation_figure(r, scenario), out / name)
            figs[name] = f"{scenario.name}/{r.controller}: friction estimated online, its confidence and the detections"
    for r in results:  # speed, friction use and s-t of a run that planned its speed or met road users
        figs.update(longitudinal.write_figures(out, r, scenario, f"{prefix}_{r.controller}" if len(results) > 1 else prefix))
    return figs
