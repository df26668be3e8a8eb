"""The ``cmpc`` sub-commands: scenarios, run, convert, reproduce, bench, sweep."""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

from cmpc.cli.common import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    _check_animate_args,
    _check_output_file_free,
    _check_output_free,
    _commonroad_metrics,
    _load_scenario,
    _metrics_table,
    _open_output,
    _progress,
    _write_animations,
    _write_run_figures,
)

__all__ = ["cmd_bench", "cmd_convert", "cmd_reproduce", "cmd_run", "cmd_scenarios", "cmd_sweep"]


# ---------------------------------------------------------------------------------- commands
def _describe_contingencies(controller) -> str:
    """``"contingency mu 0.1"``, with the kind of each obstacle contingency."""
    items = [f"{c.mu:g}" + ("" if c.kind == "friction" else f" ({c.kind})") for c in controller.contingencies]
    return "contingency mu " + (", ".join(items) or "none")


def cmd_scenarios(args) -> int:
    """``cmpc scenarios``: list the built-in scenarios and example sweeps; ``show NAME`` prints one.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit code.
    """
    from cmpc.scenarios import builtin_names, builtin_text, dumps, load

    if args.action == "show":
        if args.name in builtin_names() and not args.as_read:
            print(builtin_text(args.name), end="")  # as shipped: its comments explain its numbers
        else:
            print(dumps(_load_scenario(args.name)), end="")  # as read, every non-default setting
        return EXIT_OK
    for name in builtin_names():
        sc = load(name)
        path = sc.road.path
        patches = len(sc.road.surface.patches)
        ctrl = sc.controller
        users = ([f"{len(sc.pedestrians)} pedestrian{'s' if len(sc.pedestrians) != 1 else ''}"]
                 if sc.pedestrians else []) + (["a lead car"] if sc.lead is not None else [])
        print(
            f"{name:<20} path {path.length:6.1f} m, surface mu {sc.road.surface.mu:g}"
            f" ({patches} patch{'es' if patches != 1 else ''}), speed {float(sc.speed.ux_des(0.0)):g} m/s,"
            f" nominal mu {ctrl.nominal_mu:g}, {_describe_contingencies(ctrl)}"
            + (f" (P {', '.join(f'{p:g}' for p in ctrl.contingency_probability)})"
               if ctrl.contingency_probability else "")
            + (", friction estimated online" if ctrl.friction_estimation else "")
            + (", speed planned (longitudinal)" if ctrl.longitudinal else "")
            + (f", {' and '.join(users)}" if users else "")
        )
    from cmpc.campaigns.sweep import builtin_sweeps
    from cmpc.scenarios.loader import builtin_commonroad

    print("show one's TOML: cmpc scenarios show NAME")
    print("example sweeps (cmpc sweep NAME --out DIR): " + ", ".join(builtin_sweeps()))
    files = builtin_commonroad()
    if files:
        print("CommonRoad examples (cmpc run FILE --out DIR; needs cmpc[commonroad]): " + ", ".join(map(str, files)))
    return EXIT_OK


def cmd_run(args) -> int:
    """``cmpc run``: one closed-loop run; metrics, time series, figures and report.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit code.
    """
    from cmpc.files import write_json, write_timeseries_csv
    from cmpc.sim.loop import simulate

    _check_animate_args(args)
    scenario = _load_scenario(args.scenario, overrides=args.overrides) if args.overrides \
        else _load_scenario(args.scenario)
    solution = Path(args.commonroad_solution) if args.commonroad_solution else None
    if solution is not None:
        _check_output_file_free(solution, args.force, "--commonroad-solution")
        try:
            import commonroad  # noqa: F401
        except ImportError:
            raise UsageError("--commonroad-solution needs commonroad-io: pip install 'cmpc[commonroad]'") from None
    if args.controller == "cmpc" and not scenario.controller.contingencies:
        raise UsageError(f"scenario {scenario.name!r} defines no contingency (controller.contingency_mu is empty, no [[controller.contingencies]]); use --controller dmpc")
    if scenario.plant.model == "commonroad-std":
        from cmpc.sim.std_plant import import_vehiclemodels

        try:
            import_vehiclemodels()
        except ImportError as exc:
            raise UsageError(str(exc)) from None
    out = Path(args.out)
    _check_output_free(out, args.force)
    if args.animate:
        _check_frames(scenario.t_max, args)
    length = scenario.road.path.length
    bar = _progress(round(length, 1), f"{scenario.name}/{args.controller}", unit="m")
    bar.bar_format = "{l_bar}{bar}| {n:.0f}/{total:.0f} m [{elapsed}<{remaining}]"
    last = [0.0]

    def progress(frac: float) -> None:  # fraction of the path covered
        done = round(frac * length, 1)
        bar.update(done - last[0])
        last[0] = done

    t0 = time.perf_counter()
    result = simulate(scenario, args.controller, progress=progress)
    bar.close()
    from cmpc.campaigns.reproduce import run_key

    key = run_key(scenario.name, result.controller)
    metrics = {"runs": {key: result.metrics}, "wall_time_s": time.perf_counter() - t0,
               "plant_model": scenario.plant.model, **_commonroad_metrics(scenario)}
    with _open_output(out, args.force) as tmp:
        write_json(tmp / "metrics.json", metrics)
        write_timeseries_csv(tmp / "timeseries.csv", result)
        animations = _write_animations(tmp, [(result, scenario)], args, out) if args.animate else None
        figures = {}
        if not args.no_figures:
            from cmpc.report import figures as plots
            from cmpc.report.html import write_report

            figures.update(_write_run_figures(tmp, [result], scenario, "run"))
            plots.save(plots.phase_figure(result, scenario), tmp / "phase_plane.png")
            figures["phase_plane.png"] = "(beta, r) phase plane with the stability envelopes"
            write_report(tmp, metrics, figures, title=f"cmpc run: {key}", animations=animations)
    if solution is not None:
        from cmpc.report.commonroad import write_commonroad_solution

        write_commonroad_solution(result, scenario, solution)
    print(_metrics_table(metrics["runs"]))
    if result.end_reason not in ("", "completed"):
        what = f" ({result.collision})" if result.collision else ""
        print(f"the run ended before the end of the path: {result.end_reason}{what} at t = {result.t[-1]:.2f} s")
    print(f"results: {out}/metrics.json" + ("" if args.no_figures else f", report: {out}/report.html")
          + ("" if solution is None else f", CommonRoad solution: {solution}"))
    return EXIT_OK


def cmd_convert(args) -> int:
    """``cmpc convert``: a CommonRoad scenario file as a cmpc scenario file (TOML).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit code.
    """
    from cmpc.files import write_atomic
    from cmpc.scenarios import dumps
    from cmpc.scenarios.commonroad import is_commonroad_file

    if not is_commonroad_file(args.source):
        raise UsageError(f"{args.source}: cmpc convert reads CommonRoad files (.xml, .pb)")
    out = Path(args.out)
    if out.suffix.lower() != ".toml":
        raise UsageError(f"--out must name a .toml file, got {out}")
    _check_output_file_free(out, args.force)
    for mu in [args.mu, *args.contingency_mu]:
        if not 0 < mu <= 2:
            raise UsageError(f"friction coefficients must be in (0, 2], got {mu:g}")
    scenario = _load_scenario(args.source, planning_problem_id=args.planning_problem, mu=args.mu,
                              contingency_mu=tuple(args.contingency_mu), adjacent_lanes=not args.no_adjacent_lanes)
    cr = scenario.commonroad
    text = (f"# Converted by `cmpc convert` from the CommonRoad scenario {cr.scenario_id} "
            f"(planning problem {cr.planning_problem_id}).\n"
            f"# Friction is cmpc's assumption (CommonRoad has none): surface and nominal {args.mu:g}, "
            f"contingency {', '.join(f'{m:g}' for m in args.contingency_mu)}.\n" + dumps(scenario))
    write_atomic(out, lambda f: f.write(text.encode("utf-8")))
    print(f"{out}: path {scenario.road.path.length:.1f} m along lanelets {list(cr.lanelets)} "
          f"(fit within {cr.fit_max_error_m:.3f} m), speed {float(scenario.speed.ux):g} m/s, "
          f"{len(cr.static_obstacles)} static obstacle(s) narrowing the road, "
          f"{len(cr.dynamic_obstacles_not_used)} dynamic obstacle(s) not used")
    return EXIT_OK


def cmd_reproduce(args) -> int:
    """``cmpc reproduce``: the paper's four experiments, the outcome checks, figures and report.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit code: 1 if a check failed.
    """
    from cmpc.campaigns.reproduce import REPRODUCE_RUNS, paper_checks, run_key, run_many
    from cmpc.files import write_json

    _check_animate_args(args)
    out = Path(args.out)
    _check_output_free(out, args.force)
    names = list(dict.fromkeys(s for s, _ in REPRODUCE_RUNS))  # snow first, as in the paper
    scenarios = {n: _load_scenario(n) for n in names}
    if args.animate:
        _check_frames(max(sc.t_max for sc in scenarios.values()), args)
    jobs = [(scenarios[s], k) for s, k in REPRODUCE_RUNS]
    t0 = time.perf_counter()
    bar = _progress(len(jobs), "closed-loop runs")
    results = run_many(jobs, workers=args.jobs, on_done=lambda i, r: bar.update(1))
    bar.close()
    runs = {run_key(r.scenario, r.controller): r.metrics for r in results}
    checks = paper_checks(runs)
    metrics = {
        "runs": runs,
        "checks": [c.as_dict() for c in checks],
        "all_checks_passed": all(c.passed for c in checks),
        "wall_time_s": time.perf_counter() - t0,
    }
    with _open_output(out, args.force) as tmp:
        write_json(tmp / "metrics.json", metrics)
        from cmpc.report import figures as plots
        from cmpc.report.html import write_report

        figures: dict[str, str] = {}
        plots.save(plots.fiala_figure(), tmp / "fiala.png")
        figures["fiala.png"] = "Fiala brush tire curves (front axle) for asphalt, snow and ice (paper Fig. 4)"
        by = {(r.scenario, r.controller): r for r in results}
        for name in names:
            pair = [by[(name, "dmpc")], by[(name, "cmpc")]]
            prefix = name.replace("_turn", "")
            figures.update(_write_run_figures(tmp, pair, scenarios[name], prefix))
        ice_cmpc = by[("ice_turn", "cmpc")]
        plots.save(plots.phase_figure(ice_cmpc, scenarios["ice_turn"]), tmp / "phase_plane.png")
        figures["phase_plane.png"] = "CMPC on ice: (beta, r) phase plane with the snow and ice stability envelopes (paper Fig. 7)"
        plots.save(plots.solve_time_figure(results, [run_key(r.scenario, r.controller) for r in results]), tmp / "solve_times.png")
        figures["solve_times.png"] = "QP solve time and whole control-step time per step"
        animations = None
        if args.animate:
            animations = _write_animations(tmp, [(r, scenarios[r.scenario]) for r in results], args, out)
        write_report(tmp, metrics, figures, title="cmpc reproduce: the CMPC paper's snow and ice experiments",
                     extra={"checks": metrics["checks"]}, animations=animations)
    print(_metrics_table(runs))
    for c in checks:
        print(f"[{'PASS' if c.passed else 'FAIL'}] {c.name}: {c.detail}")
    print(f"report: {out / 'report.html'}")
    return EXIT_OK if metrics["all_checks_passed"] else EXIT_FAILED


def cmd_bench(args) -> int:
    """``cmpc bench``: the solve-time and step-time benchmark, as a JSON report.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit code.
    """
    from cmpc.bench.run import BenchConfig, format_table, run_bench
    from cmpc.files import write_json
    from cmpc.solvers import DEFAULT_BACKEND, available_backends

    backend = DEFAULT_BACKEND if args.backend is None else args.backend
    if backend not in available_backends():
        raise UsageError(f"unknown or unavailable backend {backend!r}; available: {available_backends()}")
    out = Path(args.out)
    _check_output_file_free(out, args.force)
    if args.peers:
        from cmpc.bench.peers import require_peers

        try:
            require_peers()
        except ImportError as err:
            raise UsageError(f"--peers: {err}") from None
    cfg = BenchConfig.quick() if args.quick else BenchConfig()
    cfg = replace(cfg, backend=backend, peers=args.peers, profile=args.profile)
    report = run_bench(cfg, progress=lambda msg: print(f"bench: {msg}", file=sys.stderr))
    write_json(out, report)
    print(format_table(report))
    print(f"written: {out}")
    return EXIT_OK


def _sweep_table(summary: dict) -> str:
    head = f"{'controller':<11} {'trials':>6} {'errors':>6} {'success':>8} {'edge+ mean':>10} {'p95 m':>7} {'max m':>7}"
    lines = [head, "-" * len(head)]
    for name, c in summary["controllers"].items():
        rate = "-" if c["success_rate"] is None else f"{100 * c['success_rate']:.0f}%"
        ex = c["edge_excess_m"] or {}
        cells = [f"{ex[k]:.3f}" if k in ex else "-" for k in ("mean", "p95", "max")]
        lines.append(f"{name:<11} {c['trials']:>6d} {c['errors']:>6d} {rate:>8} {cells[0]:>10} {cells[1]:>7} {cells[2]:>7}")
    return "\n".join(lines)


def cmd_sweep(args) -> int:
    """``cmpc sweep``: run a sweep file's trials in parallel; table, summary and figures.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        The exit code: 1 if trials could not be run (their worker failed).
    """
    from cmpc.campaigns.sweep import (
        SweepOutputError,
        SweepSpecError,
        expand,
        load_spec,
        run_sweep,
    )

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers sets the local pool; with --scheduler the Dask cluster's workers run the trials")
    if args.resume and args.force:
        raise UsageError("give --resume or --force, not both")
    if args.out is None and not args.dry_run:
        raise UsageError("the following arguments are required: --out")
    try:
        spec = load_spec(args.spec)
        trials = expand(spec)
    except SweepSpecError as exc:
        raise UsageError(str(exc)) from None
    n_points = spec.n_points
    print(f"sweep {spec.name}: {len(trials)} trials = {n_points} point{'s' if n_points != 1 else ''} x "
          f"{len(spec.controllers)} controller{'s' if len(spec.controllers) != 1 else ''} "
          f"({', '.join(spec.controllers)}); varied: {', '.join(spec.parameters) or 'nothing'}")
    if args.dry_run:
        return EXIT_OK
    out = Path(args.out)
    bar = None

    def progress(done: int, failed: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=done, desc=f"sweep {spec.name}", unit="trial", file=sys.stderr,
                       dynamic_ncols=True, leave=False)
        else:
            bar.update(done - bar.n)
        bar.set_postfix_str(f"failed {failed}", refresh=True)

    try:
        outcome = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                            force=args.force, figures=not args.no_figures, progress=progress, trials=trials)
    except (SweepOutputError, ConnectionError, ImportError) as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished trials are kept in {out}; continue with --resume", file=sys.stderr)
        raise
    finally:
        if bar is not None:
            bar.close()
    s = outcome.summary
    print(f"{outcome.executor}: {outcome.ran} trials run, {outcome.skipped} found done, "
          f"{outcome.errors} raised, {outcome.wall_time_s:.1f} s")
    print(_sweep_table(s))
    print(f"success: {s['success_definition']}")
    print(f"results: {out / 'trials.parquet'}, {out / 'summary.json'}"
          + "".join(f", {out / name}" for name in outcome.figures))
    if outcome.lost:
        print(f"error: {outcome.lost} trials could not be run ({outcome.lost_reason}); run them with --resume",
              file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _check_frames(t_max: float, args) -> None:
    """Fail before any run if the longest run (``t_max``) would need too many animation frames."""
    from cmpc.report.animation import check_frame_count

    try:
        check_frame_count(t_max, args.fps, args.playback_speed)
    except ValueError as err:
        raise UsageError(f"--animate: {err} (a run's time limit: {t_max:g} s)") from None
