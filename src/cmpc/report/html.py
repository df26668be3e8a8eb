"""A self-contained HTML report of the experiments: metrics table, checks, figures, animations.

:func:`write_report` writes ONE offline page, ``out_dir/report.html``: inline CSS, no external
fonts or links, every figure embedded as a ``data:image/png;base64`` URI read from the PNG files
(written before by :mod:`cmpc.report.figures`). Animations (GIF or MP4, written before by
:mod:`cmpc.report.animation`) are too large to inline: the page refers to them by paths relative
to ``out_dir``, so the folder can be moved whole, and shows a loading bar over each until it has
loaded (one small inline script; without scripts the bars stay and the animations still play).
Every string that enters the page is HTML-escaped.

Data in: the ``metrics.json`` dictionary (``{"runs": {"<scenario>/<controller>": {...}}}``,
the keys of :func:`cmpc.sim.metrics.compute_metrics`), the figure files by name, optional notes,
checks and captions.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

from cmpc.report.comparison import COMPARISON_COLUMNS, comparison_rows

__all__ = ["write_report", "METRIC_COLUMNS", "LONGITUDINAL_COLUMNS", "DEFAULT_CAPTIONS"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_GIF_SIGNATURES = (b"GIF87a", b"GIF89a")

# (header, metric key, sub-key or None, decimals): the columns of the metrics table.
METRIC_COLUMNS: tuple[tuple[str, str, str | None, int], ...] = (
    ("completed", "completed", None, 0),
    ("max edge excess [m]", "max_edge_excess_m", None, 3),
    ("max |e| [m]", "max_abs_e_m", None, 3),
    ("min e [m]", "min_e_m", None, 3),
    ("rms e [m]", "rms_e_m", None, 3),
    ("max |\u03b2| [rad]", "max_abs_beta_rad", None, 4),
    ("max |r| [rad/s]", "max_abs_r_radps", None, 3),
    ("steer reversals", "steer_reversals", None, 0),
    ("reversals / 100 m", "steer_reversals_per_100m", None, 1),
    ("steer TV [deg / 100 m]", "steer_tv_deg_per_100m", None, 1),
    ("solver failures", "solver_failures", None, 0),
    ("solve p50 [ms]", "solve_ms", "p50", 2),
    ("solve p95 [ms]", "solve_ms", "p95", 2),
    ("step p50 [ms]", "step_ms", "p50", 2),
    ("step p95 [ms]", "step_ms", "p95", 2),
    ("steps", "steps", None, 0),
)

# The second table: speed, braking and road users (cmpc.sim.metrics.longitudinal_metrics), shown
# when a run has these metrics.
LONGITUDINAL_COLUMNS: tuple[tuple[str, str, str | None, int], ...] = (
    ("collided", "collided", None, 0),
    ("min clearance [m]", "min_clearance_m", None, 2),
    ("min gap [m]", "min_gap_m", None, 2),
    ("min speed [m/s]", "min_speed_mps", None, 2),
    ("max |a_x| [m/s\u00b2]", "max_abs_ax_mps2", None, 2),
    ("peak decel. [m/s\u00b2]", "max_decel_mps2", None, 2),
    ("travel time [s]", "travel_time_s", None, 2),
    ("max friction use", "max_friction_use", None, 2),
    ("accelerations", "accel_source", None, 0),
)

# Captions for the figure names that `cmpc reproduce` writes; others need extra["captions"].
DEFAULT_CAPTIONS: dict[str, str] = {
    "fiala": (
        "Fiala brush tire of the front axle on asphalt, snow and ice (paper Fig. 4). Cornering "
        "stiffness is the same on every surface; the linear region shrinks with friction. Dots mark "
        "the saturation slip, ticks the 95 %-of-peak band the MPC's steering envelope keeps to."
    ),
    "snow": (
        "DMPC and CMPC on the snow-covered turn (paper Fig. 5). Closed loop green; nominal horizon "
        "blue; contingency (ice) horizon red; every fifth of the 50 horizon nodes marked; black "
        "squares are the car when the plan was made."
    ),
    "ice": (
        "DMPC and CMPC on the iced turn (paper Fig. 6). Ice cyan, road boundary grey. Neither "
        "controller knows where the ice is; CMPC's contingency plans for it everywhere."
    ),
    "phase": (
        "CMPC on ice in the (\u03b2, r) phase plane (paper Fig. 7): stability envelopes of snow "
        "(blue) and ice (red), the plans of one control step and the closed loop (green)."
    ),
    "timeseries": (
        "Steer angle, lateral error with the limits of the CG, the largest slacks of each step's "
        "plans and the friction under the front axle, against progress along the path."
    ),
    "solve_times": (
        "QP solve time and whole control-step time (shift, linearize, discretize, assemble, "
        "solve) per step, and their distributions. Timings depend on the machine and its load."
    ),
}

_DEFAULT_TITLES: dict[str, str] = {
    "fiala": "Tire model: Fiala curves (paper Fig. 4)",
    "snow": "Snow-covered turn (paper Fig. 5)",
    "ice": "Iced turn (paper Fig. 6)",
    "phase": "Phase plane and stability envelopes (paper Fig. 7)",
    "timeseries": "Time series along the path",
    "solve_times": "Solve and step times",
    "snow_runs": "Snow-covered turn (paper Fig. 5)",
    "ice_runs": "Iced turn (paper Fig. 6)",
    "phase_plane": "Phase plane and stability envelopes (paper Fig. 7)",
    "snow_timeseries": "Snow: time series along the path",
    "ice_timeseries": "Ice: time series along the path",
}

_HOW_TO_READ = (
    "Each run is named <scenario>/<controller>. DMPC plans one trajectory with the nominal "
    "friction (snow); CMPC plans a nominal and a contingency trajectory (ice) that share the first "
    "steering command, so the car always keeps a way to stay on the road should the friction drop. "
    "In the road figures the closed-loop path of the car's centre of gravity is green, the nominal "
    "plan blue and the contingency plan red; the CG must stay half a body width (0.9 m by default) "
    "inside an edge. 'max edge excess' is the largest distance the body lay beyond a road edge (0 "
    "if never); e is the lateral error, positive to the left of the path. The paper's outcome: on "
    "snow both controllers stay on the road, DMPC close to the centerline and CMPC swinging wide "
    "before the turn; on ice DMPC leaves the road by metres and CMPC by about 0.2 m at most."
)

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1200px; padding: 0 1em; color: #222; line-height: 1.45; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.25em; margin-top: 1.8em; border-bottom: 1px solid #ddd; padding-bottom: 0.2em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.8em 0; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.55em; text-align: right; }
th { background: #f2f2f2; }
td.name, th.name { text-align: left; white-space: nowrap; }
td.pass { color: #176b1f; font-weight: bold; text-align: center; }
td.fail { color: #b00020; font-weight: bold; text-align: center; }
figure { margin: 1em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #444; margin-top: 0.4em; }
.notes li { margin: 0.2em 0; }
.small { font-size: 0.85em; color: #555; }
.anim { position: relative; display: inline-block; min-width: 320px; min-height: 60px; }
.anim img, .anim video { max-width: 100%; height: auto; border: 1px solid #eee; display: block; }
.anim .loading { position: absolute; top: 0.6em; left: 0.6em; right: 0.6em; font-size: 0.85em;
                 background: rgba(255, 255, 255, 0.9); padding: 0.3em 0.5em; }
.anim .loading progress { width: 100%; }
.anim .failed { color: #b00020; }
"""

# Removes each animation's loading bar when its file has loaded, or says that it failed to load.
_LOADING_SCRIPT = """
document.querySelectorAll(".anim").forEach(function (box) {
  var media = box.querySelector("img, video"), bar = box.querySelector(".loading");
  if (!media || !bar) { return; }
  function done() { bar.remove(); box.dataset.state = "loaded"; }
  function failed() {
    box.dataset.state = "failed";
    bar.textContent = "could not load " + box.dataset.file + " (the report expects it next to report.html)";
    bar.className = "loading failed";
  }
  if (media.tagName === "IMG") {
    if (media.complete && media.naturalWidth > 0) { done(); }
    else if (media.complete) { failed(); }
    else { media.addEventListener("load", done); media.addEventListener("error", failed); }
  } else {
    if (media.readyState >= 2) { done(); }
    else if (media.error) { failed(); }
    else { media.addEventListener("loadeddata", done); media.addEventListener("error", failed); }
  }
});
"""

_EXTRA_KEYS = ("checks", "captions", "info")
_ANIMATION_KEYS = ("gif", "mp4", "caption")


def _e(value: object) -> str:
    return html.escape(str(value), quote=True)


def _fmt(value: object, decimals: int) -> str:
    if value is None:
        return "\u2013"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return f"{value:.{decimals}f}" if decimals else f"{value:.0f}"
    return str(value)


def _metric(run: Mapping, key: str, sub: str | None) -> object:
    value = run.get(key)
    if sub is not None:
        value = value.get(sub) if isinstance(value, Mapping) else None
    return value


# Titles of the figures of cmpc.report.longitudinal, by the end of their name (after the prefix).
_SUFFIX_TITLES: dict[str, str] = {
    "_speed_force": "Speed and longitudinal force",
    "_friction": "Friction use",
    "_st": "Progress against time: the car, the road users and the plans",
}


def _title(name: str) -> str:
    if name in _DEFAULT_TITLES:
        return _DEFAULT_TITLES[name]
    for suffix, title in _SUFFIX_TITLES.items():
        if name.endswith(suffix) and len(name) > len(suffix):
            return f"{title} ({name[: -len(suffix)].replace('_', ' ')})"
    return name.replace("_", " ")


def _metrics_table(runs: Mapping[str, Mapping], columns=METRIC_COLUMNS, css: str = "metrics") -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h, *_ in columns)
    rows = []
    for name, run in runs.items():
        if not isinstance(run, Mapping):
            raise ValueError(f"metrics['runs'][{name!r}] must be a mapping of metrics, got {type(run).__name__}")
        cells = []
        for _, key, sub, dec in columns:
            value = _metric(run, key, sub)
            cls = ""
            if key == "completed" and isinstance(value, bool):
                cls = ' class="pass"' if value else ' class="fail"'
            if key == "collided" and isinstance(value, bool):
                cls = ' class="fail"' if value else ' class="pass"'
            cells.append(f"<td{cls}>{_e(_fmt(value, dec))}</td>")
        rows.append(f'<tr><td class="name">{_e(name)}</td>{"".join(cells)}</tr>')
    return (
        f'<table class="{css}">\n<tr><th class="name">run</th>{head}</tr>\n'
        + "\n".join(rows)
        + "\n</table>"
    )


def _comparison_table(rows: list[dict]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h, *_ in COMPARISON_COLUMNS)
    body = []
    for row in rows:
        cells = ""
        for _, key, dec in COMPARISON_COLUMNS:
            value = row.get(key)
            cls = (' class="fail"' if value else ' class="pass"') if isinstance(value, bool) else ""
            cells += f"<td{cls}>{_e(_fmt(value, dec))}</td>"
        body.append(f'<tr><td class="name">{_e(row["scenario"])}</td>{cells}</tr>')
    return (
        f'<table class="comparison">\n<tr><th class="name">scenario</th>{head}</tr>\n'
        + "\n".join(body)
        + "\n</table>"
    )


def _checks_table(checks: Iterable[Mapping]) -> str:
    rows = []
    n_pass = n_all = 0
    for i, chk in enumerate(checks):
        if not isinstance(chk, Mapping) or "name" not in chk or "passed" not in chk:
            raise ValueError(f"extra['checks'][{i}] must be a mapping with 'name' and 'passed', got {chk!r}")
        passed = bool(chk["passed"])
        n_all += 1
        n_pass += passed
        verdict = '<td class="pass">pass</td>' if passed else '<td class="fail">FAIL</td>'
        detail = chk.get("detail", "")
        rows.append(f'<tr><td class="name">{_e(chk["name"])}</td>{verdict}'
                    f'<td class="name">{_e("" if detail is None else detail)}</td></tr>')
    return (
        f"<p>{n_pass} of {n_all} checks passed.</p>\n"
        '<table class="checks">\n<tr><th class="name">check</th><th>result</th><th class="name">detail</th></tr>\n'
        + "\n".join(rows)
        + "\n</table>"
    )


def _info_table(info: Mapping) -> str:
    rows = "\n".join(f'<tr><td class="name">{_e(k)}</td><td class="name">{_e(v)}</td></tr>' for k, v in info.items())
    return f'<table class="info">\n{rows}\n</table>'


def _embed(out_dir: Path, name: str, file: str | os.PathLike) -> str:
    path = Path(file)
    if not path.is_absolute():
        path = out_dir / path
    if not path.is_file():
        raise ValueError(f"figure {name!r}: PNG file not found: {path}")
    data = path.read_bytes()
    if not data.startswith(_PNG_SIGNATURE):
        raise ValueError(f"figure {name!r}: {path} is not a PNG file")
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _relative_media(out_dir: Path, run: str, kind: str, file: str | os.PathLike) -> str:
    """``file`` as a URL path relative to ``out_dir``, after checking that it is a GIF or an MP4 there."""
    path = Path(file)
    full = path if path.is_absolute() else out_dir / path
    if not full.is_file():
        raise ValueError(f"animation {run!r}: {kind.upper()} file not found: {full}")
    try:
        rel = full.resolve().relative_to(out_dir.resolve())
    except ValueError:
        raise ValueError(f"animation {run!r}: {full} is not inside {out_dir}; the report refers to animations "
                         "by relative paths, so they must lie in its folder") from None
    with open(full, "rb") as fh:
        head = fh.read(12)
    if kind == "gif" and not head.startswith(_GIF_SIGNATURES):
        raise ValueError(f"animation {run!r}: {full} is not a GIF file")
    if kind == "mp4" and head[4:8] != b"ftyp":
        raise ValueError(f"animation {run!r}: {full} is not an MP4 file")
    return rel.as_posix()


def _animation_html(out_dir: Path, run: str, spec: Mapping) -> str:
    if not isinstance(spec, Mapping):
        raise ValueError(f"animations[{run!r}] must map 'gif'/'mp4'/'caption' to values, got {type(spec).__name__}")
    unknown = sorted(set(spec) - set(_ANIMATION_KEYS))
    if unknown:
        raise ValueError(f"animations[{run!r}]: unknown key(s) {unknown}; known: {list(_ANIMATION_KEYS)}")
    files = {k: _relative_media(out_dir, run, k, spec[k]) for k in ("gif", "mp4") if spec.get(k) is not None}
    if not files:
        raise ValueError(f"animations[{run!r}] names no file: give 'gif', 'mp4' or both")
    label = f"animation of {run}"
    if "mp4" in files:  # a video can be paused and scrubbed; the GIF stays as a link
        main, media = files["mp4"], (f'<video src="{_e(files["mp4"])}" controls autoplay muted loop playsinline '
                                     f'preload="auto" aria-label="{_e(label)}"></video>')
    else:
        main, media = files["gif"], f'<img src="{_e(files["gif"])}" alt="{_e(label)}">'
    links = " · ".join(f'<a href="{_e(f)}">{k.upper()}</a>' for k, f in files.items())
    caption = spec.get("caption") or ""
    return (
        f'<figure>\n<div class="anim" data-file="{_e(main)}">'
        f'<div class="loading">loading {_e(main)}… <progress></progress></div>{media}</div>\n'
        f"<figcaption>{_e(caption)}{' ' if caption else ''}Files: {links}.</figcaption>\n</figure>"
    )


def write_report(
    out_dir: Path,
    metrics: dict,
    figures: dict[str, str],
    title: str,
    notes: Iterable[str] = (),
    extra: dict | None = None,
    animations: Mapping[str, Mapping] | None = None,
) -> Path:
    """Write ``out_dir/report.html``, one self-contained offline page.

    Parameters
    ----------
    out_dir : Path
        Directory of the report; relative figure paths are taken from here.
    metrics : dict
        The ``metrics.json`` content, ``{"runs": {"<scenario>/<controller>": {...}}, ...}``.
    figures : dict of str to str
        In display order, either figure name -> PNG file (relative to ``out_dir`` or absolute;
        the names of :data:`DEFAULT_CAPTIONS` have captions, others take theirs from
        ``extra["captions"]`` or show none), or PNG file -> caption (a key ending in ``.png``
        whose value does not).
    title : str
    notes : iterable of str
        Short remarks listed under the title.
    extra : dict, optional
        ``"checks"``: list of ``{"name", "passed", "detail"}`` shown as a table;
        ``"captions"``: figure name -> caption; ``"info"``: key -> value shown as a small table
        (e.g. CPU, solver). Other keys are rejected.
    animations : mapping, optional
        Run name -> ``{"gif": file, "mp4": file, "caption": str}`` (either file or both; files
        inside ``out_dir``, relative to it or absolute), shown in order after the figures: the MP4
        as a video when given, else the GIF, each behind a loading bar until it has loaded.

    Returns
    -------
    Path
        The report file.
    """
    out_dir = Path(out_dir)
    if not isinstance(metrics, Mapping) or not isinstance(metrics.get("runs"), Mapping):
        raise ValueError("metrics must be a mapping with a 'runs' mapping (the metrics.json shape)")
    if not isinstance(figures, Mapping):
        raise ValueError(f"figures must map names to PNG files, got {type(figures).__name__}")
    if animations is not None and not isinstance(animations, Mapping):
        raise ValueError(f"animations must map run names to their files, got {type(animations).__name__}")
    if isinstance(notes, str):
        raise ValueError("notes must be a list of strings, got a single string")
    extra = dict(extra or {})
    unknown = sorted(set(extra) - set(_EXTRA_KEYS))
    if unknown:
        raise ValueError(f"write_report: unknown extra key(s) {unknown}; known: {list(_EXTRA_KEYS)}")
    captions = dict(DEFAULT_CAPTIONS)
    captions.update(extra.get("captions") or {})
    out_dir.mkdir(parents=True, exist_ok=True)

    parts = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{_e(title)}</h1>",
    ]
    notes = [str(n) for n in notes]
    if notes:
        parts.append('<ul class="notes">' + "".join(f"<li>{_e(n)}</li>" for n in notes) + "</ul>")
    if extra.get("info"):
        parts += ["<h2>Set-up</h2>", _info_table(extra["info"])]
    parts += ["<h2>How to read this report</h2>", f"<p>{_e(_HOW_TO_READ)}</p>"]
    parts += ["<h2>Metrics</h2>", _metrics_table(metrics["runs"])]
    parts.append('<p class="small">Solve: the QP backend alone; step: the whole control step '
                 "(shift, linearize, discretize, assemble, solve). Times are wall-clock on the machine "
                 "that ran the experiments.</p>")
    runs = metrics["runs"]
    if any(isinstance(r, Mapping) and any(key in r for _, key, *_ in LONGITUDINAL_COLUMNS) for r in runs.values()):
        parts += ['<h2 id="speed-and-road-users">Speed, braking and road users</h2>',
                  _metrics_table(runs, LONGITUDINAL_COLUMNS, "longitudinal")]
        parts.append('<p class="small">Clearance: the smallest distance between the car\'s body and a '
                     "pedestrian's footprint while it is on the road; gap: bumper to bumper behind the lead "
                     "vehicle; friction use: sqrt(a_x\u00b2 + a_y\u00b2) / (\u03bc g) with \u03bc the axles' "
                     "friction weighted by their loads; accelerations: logged by the loop, or from the state "
                     "for a run that logged none. A dash: no such road user, a pedestrian never on the road, "
                     "or a run that did not reach the end.</p>")
    rows = comparison_rows(runs)
    if rows:
        parts += ['<h2 id="comparison">CMPC against DMPC</h2>', _comparison_table(rows)]
        parts.append('<p class="small">For each scenario with both runs that planned the speed or met road '
                     "users: the time to the end of the path and its difference (what preparing for the "
                     "contingency cost), and the peak deceleration.</p>")
    if extra.get("checks") is not None:
        parts += ["<h2>Checks</h2>", _checks_table(extra["checks"])]
    for key, value in figures.items():
        key, value = str(key), str(value)
        if key.lower().endswith(".png") and not value.lower().endswith(".png"):
            file, name, caption = key, Path(key).stem, value  # {file: caption}
        else:
            file, name = value, key  # {name: file}
            caption = captions.get(name, "")
        uri = _embed(out_dir, name, file)
        parts.append(f'<h2 id="{_e(name)}">{_e(_title(name))}</h2>')
        parts.append("<figure>")
        parts.append(f'<img src="{uri}" alt="{_e(name)}">')
        if caption:
            parts.append(f"<figcaption>{_e(caption)}</figcaption>")
        parts.append("</figure>")
    if animations:
        parts.append('<h2 id="animations">Animations of the runs</h2>')
        parts.append('<p class="small">Each run as it was driven: the car\'s body and front wheels, the closed '
                     "loop so far (green), the nominal plan (blue) and the contingency plans (red) of the latest "
                     "kept plan, the road edges and the friction patches; on the right a close-up that follows "
                     "the car.</p>")
        for run, spec in animations.items():
            parts.append(f"<h3>{_e(run)}</h3>")
            parts.append(_animation_html(out_dir, str(run), spec))
        parts.append(f"<script>{_LOADING_SCRIPT}</script>")
    parts += ["</body>", "</html>", ""]
    path = out_dir / "report.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
