"""The ``cmpc`` command line: reproduce, run, convert, sweep, bench, scenarios.

Exit codes: 0 success; 1 the command ran but an expected outcome failed (``reproduce`` checks;
``sweep`` trials that could not be run, see ``--resume``); 2 bad input (a one-line message on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import sys

from cmpc.cli.commands import (
    cmd_bench,
    cmd_convert,
    cmd_reproduce,
    cmd_run,
    cmd_scenarios,
    cmd_sweep,
)
from cmpc.cli.common import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, UsageError, _Parser

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "UsageError", "build_parser", "main"]


# ---------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``cmpc`` and its sub-commands (bad input raises a one-line error)."""
    from cmpc import __version__

    p = _Parser(prog="cmpc", description="Contingency Model Predictive Control for automated vehicles.")
    p.add_argument("--version", action="version", version=f"cmpc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def animate_flags(r) -> None:
        r.add_argument("--animate", action="store_true",
                       help="also write an animation of each run (GIF; MP4 too when ffmpeg is installed) into animations/")
        r.add_argument("--fps", type=float, default=None, help="animation frame rate [frames/s] (default 20, at most 50)")
        r.add_argument("--playback-speed", type=float, default=None, metavar="X",
                       help="simulated seconds per second of animation (default 1: real time); "
                            "a frame every X / fps seconds of the run")

    r = sub.add_parser("reproduce", help="run the paper's snow and ice experiments, write metrics, figures and report")
    r.add_argument("--out", required=True, help="output folder (metrics.json, PNG figures, report.html)")
    r.add_argument("--force", action="store_true", help="replace the output folder if it exists")
    r.add_argument("--jobs", type=int, default=None, help="parallel processes (default: number of cores)")
    animate_flags(r)
    r.set_defaults(func=cmd_reproduce)

    r = sub.add_parser("run", help="one closed-loop run of a scenario")
    r.add_argument("scenario", help="built-in scenario name (see `cmpc scenarios`), a TOML file, or a CommonRoad file (.xml, .pb)")
    r.add_argument("--controller", choices=("dmpc", "cmpc"), default="cmpc")
    r.add_argument("--out", required=True, help="output folder (metrics.json, timeseries.csv, figures, report.html)")
    r.add_argument("--force", action="store_true", help="replace the output folder (and the solution file) if it exists")
    r.add_argument("--no-figures", action="store_true", help="write metrics and time series only")
    animate_flags(r)
    r.add_argument("--commonroad-solution", metavar="FILE.xml", default=None,
                   help="also write the closed-loop trajectory as a CommonRoad solution file")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="change one value of a TOML scenario before the run (repeatable): a key path as "
                        "in sweep files and a TOML value, e.g. --set controller.longitudinal=false "
                        "or --set 'surface.patches[0].mu=0.12'")
    r.set_defaults(func=cmd_run)

    r = sub.add_parser("convert", help="convert a CommonRoad scenario to a cmpc scenario file (TOML)")
    r.add_argument("source", metavar="FILE.xml", help="CommonRoad scenario (.xml or .pb)")
    r.add_argument("--out", required=True, metavar="FILE.toml", help="scenario file to write")
    r.add_argument("--force", action="store_true", help="replace the file if it exists")
    r.add_argument("--planning-problem", type=int, default=None, metavar="ID",
                   help="which planning problem (default: the lowest id)")
    r.add_argument("--mu", type=float, default=0.9, help="surface and nominal friction (default: 0.9, dry asphalt)")
    r.add_argument("--contingency-mu", type=float, nargs="+", default=[0.25], metavar="MU",
                   help="the contingencies' friction (default: 0.25, snow)")
    r.add_argument("--no-adjacent-lanes", action="store_true",
                   help="keep to the route's own lanes (default: widen over adjacent same-direction lanes without a solid line)")
    r.set_defaults(func=cmd_convert)

    r = sub.add_parser("bench", help="solve-time and step-time benchmark (JSON report)")
    r.add_argument("--out", required=True, help="JSON file to write")
    r.add_argument("--force", action="store_true", help="replace the file if it exists")
    r.add_argument("--quick", action="store_true", help="a tiny configuration (seconds; for checking the tool)")
    r.add_argument("--backend", default=None,
                   help="QP backend to measure (default: riccati, or piqp where its C extension is not built)")
    r.add_argument("--peers", action="store_true",
                   help="also measure HPIPM on the same QPs and do-mpc's NMPC on the iced turn (extra 'peers'; minutes)")
    r.add_argument("--profile", action="store_true",
                   help="split the DMPC and CMPC steps into phases (shift ... unpack) and report each one's median")
    r.set_defaults(func=cmd_bench)

    r = sub.add_parser("sweep", help="run a sweep file's many variations of a scenario in parallel (Parquet table, summary)")
    r.add_argument("spec", metavar="SPEC.toml", help="sweep file: a base scenario, the parameters to vary, the controllers")
    r.add_argument("--out", default=None, help="output folder (trials.parquet, summary.json, PNG figures, sweep.json)")
    r.add_argument("--force", action="store_true", help="delete the output folder first if it exists")
    r.add_argument("--resume", action="store_true", help="continue the sweep in the output folder; finished trials are kept")
    r.add_argument("--workers", type=int, default=None, help="processes of the local pool (default: number of cores)")
    r.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on a Dask distributed cluster, e.g. tcp://host:8786 (workers need cmpc installed)")
    r.add_argument("--no-figures", action="store_true", help="write the table and summary.json only")
    r.add_argument("--dry-run", action="store_true", help="check the sweep file and count its trials; run nothing")
    r.set_defaults(func=cmd_sweep)

    r = sub.add_parser(
        "scenarios", help="list the built-in scenarios; 'show NAME' prints one's TOML to copy and edit",
        description="List the built-in scenarios (the default), or print one's TOML.",
        epilog="examples:\n"
               "  cmpc scenarios                          list the built-ins and the example sweeps\n"
               "  cmpc scenarios show pedestrian_crossing > mine.toml   copy one, then edit it\n"
               "  cmpc run mine.toml --out runs/mine      run the copy",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    r.set_defaults(func=cmd_scenarios, action="list")
    acts = r.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    acts.add_parser("list", help="list the built-in scenarios and example sweeps (the default)")
    show = acts.add_parser(
        "show", help="print a scenario's TOML (a built-in as shipped, with its comments)",
        description="Print a scenario as TOML: a built-in as shipped (with the comments that explain its "
                    "numbers), a file as cmpc reads it. The text loads to the same scenario.")
    show.add_argument("name", help="built-in name (see `cmpc scenarios`) or scenario file (TOML or CommonRoad)")
    show.add_argument("--as-read", action="store_true",
                      help="print the scenario as cmpc reads it, every setting that differs from the "
                           "defaults, without comments (always so for a file)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``cmpc`` with ``argv``; return the exit code (0 ok, 1 an outcome failed, 2 bad input).

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: ``sys.argv[1:]``).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            parser.print_help()
            return EXIT_BAD_INPUT
        if getattr(args, "jobs", None) is not None and args.jobs < 1:
            raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
        return args.func(args)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
