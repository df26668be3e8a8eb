"""``cmpc bench``: solve-time and step-time statistics of the controller.

The README's "Speed" section names the report's keys.

A benchmark, not a test: it measures and reports, it never passes or fails on time. All the
figures of one report come from one process on one machine, so their ratios are meaningful
even where the absolute numbers move with the machine's load.

What it measures:

* DMPC and CMPC on the ice reference scenario in closed loop: per control step the QP solve
  time, the whole step time (shift, linearize, discretize, assemble, solve) and the iterations.
* The same scenario's CMPC with ``longitudinal = true`` (:mod:`cmpc.mpc.longitudinal`) in the
  same closed loop, and the ratios of its step and solve times to the steering-only CMPC's.
* A CVXPY + Clarabel baseline: the same QPs (recorded in the CMPC/DMPC runs), written with CVXPY
  parameters (:mod:`cmpc.bench.cvxpy_baseline`) and solved in the same process; its step time is our model
  time of that step plus the parameter update and the CVXPY solve. The CMPC loop runs again just
  before and just after the replay, so that the ratio can also be taken against loops timed
  beside it, with the host's drift over it (``bracket``).
* Scaling of the CMPC step with the number of horizon stages (same 12.2 s look-ahead, finer
  long stages) and with the number of contingencies.
* The same closed-loop runs with the alternative backends (PIQP's sparse solver by default), so
  the report compares the default solver with them in one process.
* With ``profile``: the DMPC and CMPC steps split into phases (shift, linearize, discretize,
  assemble, solve, unpack; :mod:`cmpc.mpc.profile`), the median of each; and the same for the
  steering-only and the longitudinal CMPC of the interleaved comparison (``cmpc_interleaved``,
  ``cmpc_longitudinal``: the longitudinal step's linearize includes its discretization).
* The plant (:mod:`cmpc.sim.plant`): one 2 ms RK4 step from states of the CMPC run, in C and in
  numpy, stepped in turn (``plant``), and the CMPC closed loop's wall time per simulated second
  with its controller's share (``closed_loop``): what a sweep of many trials pays.
* With ``peers`` (the optional extra ``peers``): HPIPM on the same recorded QPs and do-mpc's
  multi-stage NMPC in closed loop on the iced turn (:mod:`cmpc.bench.peers`).
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from threadpoolctl import threadpool_limits

from cmpc.config.controller import Contingency, Horizon
from cmpc.mpc.controller import CMPCController
from cmpc.mpc.factory import make_controller
from cmpc.scenarios.scenario import Scenario, reference_turn
from cmpc.sim import plant_kernel
from cmpc.sim.loop import simulate
from cmpc.sim.metrics import stats
from cmpc.sim.plant import Plant
from cmpc.solvers import DEFAULT_BACKEND, available_backends

__all__ = ["BenchConfig", "run_bench", "cpu_name", "format_table"]


@dataclass(frozen=True)
class BenchConfig:
    """What to measure; :meth:`quick` is a tiny configuration for tests."""

    t_max: float | None = None  # closed-loop duration [s]; None: the whole scenario
    baseline_steps: int = 150  # recorded QPs replayed through CVXPY, per controller
    scaling_t_max: float = 6.0  # closed-loop seconds per scaling point
    horizons: tuple[int, ...] = (25, 50, 100, 200)
    contingencies: tuple[int, ...] = (1, 2, 3)
    backend: str = DEFAULT_BACKEND
    alternatives: tuple[str, ...] = ("piqp",)  # also measured in closed loop (skipped if absent)
    profile: bool = False  # per-phase step times of the DMPC and CMPC runs
    peers: bool = False  # HPIPM and do-mpc (the extra "peers")
    do_mpc_s_start: float = 30.0  # [m] where the do-mpc runs start (20 m before the ice)
    do_mpc_s_end: float | None = 100.0  # [m] where they end (24 m past the arc); None: the path's end
    do_mpc_steps: int | None = None  # at most this many do-mpc steps per controller
    plant_steps: int = 2000  # plant steps timed in C and in numpy each
    do_mpc_period: float = 0.1  # [s] do-mpc's control period

    @classmethod
    def quick(cls) -> "BenchConfig":
        """A configuration that runs in seconds: short runs and two points of each scaling."""
        return cls(t_max=1.0, baseline_steps=3, scaling_t_max=0.4, horizons=(25, 50), contingencies=(1, 2),
                   do_mpc_steps=2)


def cpu_name() -> str:
    """The CPU model as the OS reports it."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _solver_version(name: str) -> str:
    import importlib.metadata as md

    if name == "riccati":
        return f"riccati (cmpc {md.version('cmpc')}: tree-structured Riccati interior point, C)"
    try:
        return f"{name} {md.version(name)}"
    except Exception:
        return name


class _Recorder:
    """Wraps ContingencyQP.update to keep the numbers of each step (for the CVXPY replay)."""

    def __init__(self, ctrl: CMPCController, keep_every: int):
        self.records = []
        self._orig = ctrl.qp.update
        self._every = max(1, keep_every)
        self._i = 0
        ctrl.qp.update = self  # type: ignore[method-assign]

    def __call__(self, x0, delta_prev, stages, prox_ref=None, last_move=None):
        if self._i % self._every == 0:
            ref = None if prox_ref is None else np.array(prox_ref)
            self.records.append((np.array(x0), float(delta_prev), stages, ref))
        self._i += 1
        return self._orig(x0, delta_prev, stages, prox_ref, last_move)


def _closed_loop(scenario: Scenario, kind: str, backend: str, t_max: float | None, keep_every: int,
                 profile: bool = False, prepare: Callable[[CMPCController, _Recorder], None] | None = None):
    """One closed loop of ``scenario``; ``prepare(ctrl, rec)`` runs before it (e.g. to wrap the step)."""
    cfg = replace(scenario.controller_config(kind), backend=backend)
    ctrl = CMPCController(cfg, scenario.road, scenario.speed, scenario.vehicle)
    if profile:
        ctrl.enable_profile()
    rec = _Recorder(ctrl, keep_every)
    if prepare is not None:
        prepare(ctrl, rec)
    sc = scenario if t_max is None else replace(scenario, sim=replace(scenario.sim, t_max=t_max, plan_every=0))
    result = simulate(sc, ctrl)
    return result, rec, ctrl


def _step_p50(scenario: Scenario, config: "BenchConfig", keep_every: int) -> float:
    """The CMPC step's median [ms] in one more closed loop of ``scenario``."""
    result, _, _ = _closed_loop(scenario, "cmpc", config.backend, config.t_max, keep_every)
    return float(np.median(result.step_ms))


def _plant_steps(scenario: Scenario, result, n: int) -> dict:
    """One plant step from ``n`` states of a closed loop, in C and in numpy in turn (microseconds)."""
    stride = max(1, result.t.size // max(1, n))
    idx = np.arange(0, result.t.size - 1, stride)
    dt = float(result.t[1] - result.t[0])
    plants = {k: Plant(scenario.vehicle, scenario.road, scenario.speed, result.state[0], options=scenario.plant)
              for k in ("c", "numpy")}
    if plants["c"]._kernel is None:
        return {"skipped": "the C extension cmpc.sim._plant is not built (or CMPC_PURE_NUMPY is set)"}
    plants["numpy"]._kernel = None  # this one steps in numpy
    times: dict = {k: [] for k in plants}
    for i in idx:
        for name, plant in plants.items():
            plant.state = np.array(result.state[i])
            t0 = time.perf_counter()
            plant.step(float(result.delta[i]), dt)
            times[name].append((time.perf_counter() - t0) * 1e6)
    out = {f"{k}_step_us": stats(np.asarray(v)) for k, v in times.items()}
    out["steps"] = int(idx.size)
    out["dt_s"] = dt
    out["ratio_numpy_over_c_p50"] = out["numpy_step_us"]["p50"] / out["c_step_us"]["p50"]
    return out


def _longitudinal_loop(scenario: Scenario, backend: str, t_max: float | None):
    """The same scenario's CMPC with ``longitudinal = true``, in the closed loop of cmpc.sim."""
    cfg = replace(scenario.controller_config("cmpc"), backend=backend, longitudinal=True)
    ctrl = make_controller(cfg, scenario.road, scenario.speed, scenario.vehicle)
    sc = scenario if t_max is None else replace(scenario, sim=replace(scenario.sim, t_max=t_max, plan_every=0))
    return simulate(sc, ctrl)


def _interleaved(scenario: Scenario, backend: str, result, profile: bool = False) -> dict:
    """Steering-only and longitudinal CMPC stepped in turn on the same measured states.

    The states are those of the steering-only closed loop at its control instants; each
    controller keeps its own plans. Stepping them in turn exposes both to the same machine load,
    so the ratio of their times holds on a shared machine where two runs one after the other
    need not (measured: a 2x swing of the longitudinal run's p50 between two such runs). The
    thread's CPU time of each step is kept too (``step_cpu_ms``): a step's wall time includes the
    time it waited for a core, its CPU time does not. With ``profile`` both controllers record
    their phases (``"profile"``).
    """
    cfg = replace(scenario.controller_config("cmpc"), backend=backend)
    ctrls = {"steering": make_controller(cfg, scenario.road, scenario.speed, scenario.vehicle),
             "longitudinal": make_controller(replace(cfg, longitudinal=True), scenario.road, scenario.speed,
                                             scenario.vehicle)}
    if profile:
        for ctrl in ctrls.values():
            ctrl.enable_profile()
    idx = np.searchsorted(result.t, result.t_ctrl - 1e-9)
    idx = np.minimum(idx, result.t.size - 1)
    times = {k: ([], [], []) for k in ctrls}
    cpu = {k: [] for k in ctrls}
    applied = {k: 0.0 for k in ctrls}
    force = 0.0
    for i, t in zip(idx, result.t_ctrl):
        for name, ctrl in ctrls.items():
            c0 = time.thread_time()
            out = ctrl.step(result.state[i], float(t), applied[name], fx_applied=force if name == "longitudinal" else None)
            cpu[name].append((time.thread_time() - c0) * 1e3)
            applied[name] = out.delta
            if out.fx is not None:
                force = out.fx
            times[name][0].append(out.step_time * 1e3)
            times[name][1].append(out.solve_time * 1e3)
            times[name][2].append(out.iterations)
    out = {name: {"step_ms": stats(np.asarray(s)), "solve_ms": stats(np.asarray(v)),
                  "iterations": stats(np.asarray(it)), "steps": len(s), "step_cpu_ms": stats(np.asarray(cpu[name]))}
           for name, (s, v, it) in times.items()}
    if profile:
        for name, ctrl in ctrls.items():
            out[name]["profile"] = ctrl.profile.p50_ms()
    return out


def _run_stats(result) -> dict:
    return {
        "solve_ms": stats(result.solve_ms),
        "step_ms": stats(result.step_ms),
        "iterations": stats(result.iterations),
        "steps": int(result.t_ctrl.size),
        "solver_failures": int(result.metrics["solver_failures"]),
    }


def _cvxpy_problem(ctrl: CMPCController):
    """The CVXPY statement of ``ctrl``'s contingency QP (:mod:`cmpc.bench.cvxpy_baseline`)."""
    from cmpc.bench.cvxpy_baseline import CvxpyContingencyQP

    return CvxpyContingencyQP(
        ctrl.config.horizon, ctrl.qp.roles, ctrl.config.weights, ctrl.params, ctrl.config.control_period
    )


def _cvxpy_interleaved(scenario: Scenario, config: "BenchConfig", keep_every: int, cq) -> dict:
    """One more CMPC closed loop in which CVXPY + Clarabel solves every ``keep_every``-th step's QP
    right after that step (outside its timing), with ``cq`` already canonicalized.

    Our steps and the baseline's are then sampled over the same minutes, so a change of the host's
    speed during the run moves both; the ratio of their medians is the one to read on a host
    whose speed drifts (the replay after the loop and the bracket around it are kept too).
    """
    solves: list[float] = []  # the baseline's solves [ms]
    solved: list[bool] = []  # per step: a baseline solve came right after it

    def prepare(ctrl: CMPCController, rec: _Recorder) -> None:
        step = ctrl.step

        def step_then_baseline(*args, **kwargs):
            out = step(*args, **kwargs)
            solved.append(bool(rec.records))
            if rec.records:  # this step's numbers were recorded: its QP
                x0, dprev, stages, prox_ref = rec.records[-1]
                rec.records.clear()  # the stage data are not kept
                t0 = time.perf_counter()
                cq.set(x0, dprev, stages, prox_ref)
                cq.solve()
                solves.append((time.perf_counter() - t0) * 1e3)
            return out

        ctrl.step = step_then_baseline  # type: ignore[method-assign]

    result, _, _ = _closed_loop(scenario, "cmpc", config.backend, config.t_max, keep_every, prepare=prepare)
    # our steps that do not come right after a baseline solve (their caches are CVXPY's); all of
    # them where every step is followed by one
    clean = ~np.concatenate(([False], solved[:-1]))
    if not clean.any():
        clean[:] = True
    ours = np.asarray(result.step_ms)[clean]
    model = float(np.median(ours - np.asarray(result.solve_ms)[clean]))
    return {
        "cmpc_step_ms": stats(ours),
        "cvxpy_step_ms": stats(np.asarray(solves) + model),
        "cvxpy_solve_ms": stats(np.asarray(solves)),
        "steps": len(solves),
        "note": "one closed loop; ours: the steps that do not follow a baseline solve; the baseline's step = "
                "their median model time + parameter update + solve",
    }


def _cvxpy_baseline(ctrl: CMPCController, result, rec: _Recorder, n: int, cq=None) -> dict:
    cq = _cvxpy_problem(ctrl) if cq is None else cq
    records = rec.records[:n]
    model_ms = np.asarray(result.step_ms) - np.asarray(result.solve_ms)  # our non-solve part
    steps, solves = [], []
    for i, (x0, dprev, stages, prox_ref) in enumerate(records):
        t0 = time.perf_counter()
        cq.set(x0, dprev, stages, prox_ref)
        status, d0, _ = cq.solve()
        elapsed = (time.perf_counter() - t0) * 1e3
        solves.append(elapsed)
        steps.append(elapsed + float(np.median(model_ms)))
    return {
        "step_ms": stats(np.asarray(steps)),
        "solve_ms": stats(np.asarray(solves)),
        "steps": len(records),
        "note": "first solve (canonicalization) included in max; step = median model time + parameter update + solve",
    }


def _scaling_horizon(scenario: Scenario, n_stages: int) -> Horizon:
    """Same 10 x 20 ms start and 12.2 s look-ahead, the rest split into n - 10 FOH stages."""
    n_long = n_stages - 10
    return Horizon.two_rate(n_short=10, dt_short=0.02, n_long=n_long, dt_long=12.0 / n_long)


def run_bench(config: BenchConfig = BenchConfig(), progress: Callable[[str], None] | None = None) -> dict:
    """Run every measurement and return the benchmark report as a dict.

    Parameters
    ----------
    config : BenchConfig
        Scenario, backend, run lengths and what to measure.
    progress : callable, optional
        Called with a short line before each measurement (the CLI prints it).

    Returns
    -------
    dict
        The report that ``cmpc bench --out`` writes (keys in the README's "Speed" section).
    """
    say = progress or (lambda msg: None)
    if config.peers:
        from cmpc.bench.peers import require_peers

        require_peers()  # before any measurement: ImportError naming the extra
    with threadpool_limits(limits=1):
        return _run_bench(config, say)


def _run_bench(config: BenchConfig, say) -> dict:
    scenario = reference_turn(ice=True)
    steps_total = int((scenario.t_max if config.t_max is None else config.t_max) / 0.02)
    keep_every = max(1, steps_total // max(1, config.baseline_steps))
    report: dict = {
        "cpu": cpu_name(),
        "python": platform.python_version(),
        "solver": _solver_version(config.backend),
        "scenario": scenario.name,
        "runs": {},
        "baselines": {"cvxpy_clarabel": {}},
    }
    ctrls, walls = {}, {}
    for kind in ("dmpc", "cmpc"):
        say(f"closed loop {kind}")
        t0 = time.perf_counter()
        result, rec, ctrl = _closed_loop(scenario, kind, config.backend, config.t_max, keep_every, config.profile)
        walls[kind] = time.perf_counter() - t0  # the controller's construction is in it (milliseconds)
        report["runs"][kind] = _run_stats(result)
        ctrls[kind] = (ctrl, result, rec)
        if config.profile:
            report.setdefault("profile", {})[kind] = ctrl.profile.p50_ms()
    cmpc_result = ctrls["cmpc"][1]
    sim_s = float(cmpc_result.t[-1] - cmpc_result.t[0])
    wall = walls["cmpc"]
    report["closed_loop"] = {"cmpc": {
        "wall_s": wall, "simulated_s": sim_s, "wall_per_simulated_s": wall / sim_s,
        "controller_share": float(np.sum(cmpc_result.step_ms)) / 1e3 / wall,
        "plant": "C" if plant_kernel.available() else "numpy"}}
    say("plant steps, C and numpy")
    report["plant"] = _plant_steps(scenario, cmpc_result, config.plant_steps)
    say("closed loop cmpc, longitudinal")
    report["runs"]["cmpc_longitudinal"] = _run_stats(_longitudinal_loop(scenario, config.backend, config.t_max))
    say("cmpc steering-only and longitudinal, interleaved on the cmpc run's states")
    inter = _interleaved(scenario, config.backend, ctrls["cmpc"][1], config.profile)
    report["longitudinal_interleaved"] = inter
    if config.profile:  # the two controllers' phases on the same states, stepped in turn
        report["profile"]["cmpc_interleaved"] = inter["steering"]["profile"]
        report["profile"]["cmpc_longitudinal"] = inter["longitudinal"]["profile"]
    report["ratio_longitudinal_cmpc_step_cpu_p50"] = (
        inter["longitudinal"]["step_cpu_ms"]["p50"] / inter["steering"]["step_cpu_ms"]["p50"]
    )
    d, c = report["runs"]["dmpc"], report["runs"]["cmpc"]
    for what in ("step", "solve"):
        for q in ("p50", "p95"):
            report[f"ratio_longitudinal_cmpc_{what}_{q}"] = (
                inter["longitudinal"][f"{what}_ms"][q] / inter["steering"][f"{what}_ms"][q]
            )
    report["ratio_cmpc_dmpc_step_p50"] = c["step_ms"]["p50"] / d["step_ms"]["p50"]
    report["ratio_cmpc_dmpc_solve_p50"] = c["solve_ms"]["p50"] / d["solve_ms"]["p50"]
    report["cmpc_step_p95_over_p50"] = c["step_ms"]["p95"] / c["step_ms"]["p50"]
    try:
        import cvxpy  # noqa: F401
    except ImportError:
        report["baselines"]["cvxpy_clarabel"] = {"skipped": "cvxpy is not installed (pip install cmpc[bench])"}
    else:
        bracket = {}
        for kind in ("dmpc", "cmpc"):
            ctrl, result, rec = ctrls[kind]
            if kind == "cmpc":  # our CMPC loop again, just before and just after CVXPY's replay
                say("closed loop cmpc, before the CVXPY + Clarabel baseline")
                bracket["cmpc_step_p50_before"] = _step_p50(scenario, config, keep_every)
            say(f"CVXPY + Clarabel baseline {kind}")
            cq = _cvxpy_problem(ctrl)
            report["baselines"]["cvxpy_clarabel"][kind] = _cvxpy_baseline(ctrl, result, rec, config.baseline_steps, cq)
        say("closed loop cmpc, after the CVXPY + Clarabel baseline")
        bracket["cmpc_step_p50_after"] = _step_p50(scenario, config, keep_every)
        say("closed loop cmpc with the CVXPY + Clarabel baseline interleaved")
        inter = _cvxpy_interleaved(scenario, config, keep_every, cq)  # cq: the CMPC problem, canonicalized
        report["baselines"]["cvxpy_clarabel"]["interleaved"] = inter
        report["speedup_vs_cvxpy_cmpc_p50_interleaved"] = inter["cvxpy_step_ms"]["p50"] / inter["cmpc_step_ms"]["p50"]
        base = report["baselines"]["cvxpy_clarabel"]["cmpc"]["step_ms"]["p50"]
        report["speedup_vs_cvxpy_cmpc_p50"] = base / c["step_ms"]["p50"]
        # The host's speed can change within a run: the ratio to the mean of the two loops that
        # bracket the replay, and the drift between them (after / before; 1 on a steady host).
        report["baselines"]["cvxpy_clarabel"]["bracket"] = bracket
        around = 0.5 * (bracket["cmpc_step_p50_before"] + bracket["cmpc_step_p50_after"])
        report["speedup_vs_cvxpy_cmpc_p50_bracketed"] = base / around
        report["cmpc_step_p50_drift_over_baseline"] = bracket["cmpc_step_p50_after"] / bracket["cmpc_step_p50_before"]
    report["alternatives"] = {}
    for name in config.alternatives:
        if name == config.backend:
            continue
        if name not in available_backends():
            report["alternatives"][name] = {"skipped": f"backend {name!r} is not installed"}
            continue
        alt = {}
        for kind in ("dmpc", "cmpc"):
            say(f"closed loop {kind} with {name}")
            result, _, _ = _closed_loop(scenario, kind, name, config.t_max, 10**9)
            alt[kind] = _run_stats(result)
        alt["solver"] = _solver_version(name)
        alt["speedup_cmpc_step_p50"] = alt["cmpc"]["step_ms"]["p50"] / c["step_ms"]["p50"]
        alt["speedup_cmpc_solve_p50"] = alt["cmpc"]["solve_ms"]["p50"] / c["solve_ms"]["p50"]
        report["alternatives"][name] = alt
    scaling: dict = {"horizon": {}, "contingencies": {}}
    for n in config.horizons:
        say(f"scaling: {n} stages")
        sc = replace(scenario, controller=replace(scenario.controller, horizon=_scaling_horizon(scenario, n)))
        res, _, _ = _closed_loop(sc, "cmpc", config.backend, config.scaling_t_max, 10**9)
        scaling["horizon"][str(n)] = stats(res.step_ms)["p50"]
    mus = (0.10, 0.15, 0.20, 0.05)
    for k in config.contingencies:
        say(f"scaling: {k} contingencies")
        cons = tuple(Contingency(mu) for mu in mus[:k])
        sc = replace(scenario, controller=replace(scenario.controller, contingencies=cons))
        res, _, _ = _closed_loop(sc, "cmpc", config.backend, config.scaling_t_max, 10**9)
        scaling["contingencies"][str(k)] = stats(res.step_ms)["p50"]
    report["scaling"] = scaling
    if config.peers:
        _peers(report, scenario, ctrls, config, say)
    h = scaling["horizon"]
    if "50" in h and "200" in h:
        report["scaling_horizon_200_over_50"] = h["200"] / h["50"]
    cc = scaling["contingencies"]
    if "1" in cc and "3" in cc:
        report["scaling_contingencies_3_over_1"] = cc["3"] / cc["1"]
    return report


def _peers(report: dict, scenario: Scenario, ctrls: dict, config: BenchConfig, say) -> None:
    """HPIPM on the recorded QPs, do-mpc in closed loop; their ratios to ours at the top level."""
    import importlib.metadata as md

    from cmpc.bench.peers import do_mpc_peer_report, hpipm_peer_report

    peers: dict = {
        "hpipm": {"solver": f"hpipm (casadi {md.version('casadi')} conic plugin)"},
        "do_mpc": {"solver": f"do-mpc {md.version('do-mpc')}, IPOPT (casadi {md.version('casadi')})"},
    }
    for kind in ("dmpc", "cmpc"):
        say(f"peer HPIPM {kind}")
        ctrl, _, rec = ctrls[kind]
        peers["hpipm"][kind] = hpipm_peer_report(ctrl, rec.records, config.backend, config.baseline_steps)
    for kind in ("dmpc", "cmpc"):
        say(f"peer do-mpc {kind}")
        peers["do_mpc"][kind] = do_mpc_peer_report(
            scenario, kind, config.do_mpc_steps, config.do_mpc_s_start, config.do_mpc_period, config.do_mpc_s_end
        )
    report["peers"] = peers
    for kind in ("dmpc", "cmpc"):
        h = peers["hpipm"][kind]
        ratio = h["ours"]["solve_ms"]["p50"] / h["solve_ms"]["p50"]
        report[f"ratio_ours_hpipm_{kind}_solve_p50"] = ratio
        report[f"speedup_vs_hpipm_{kind}_solve_p50"] = 1.0 / ratio
        d = peers["do_mpc"][kind]
        ratio = report["runs"][kind]["step_ms"]["p50"] / d["step_ms"]["p50"]
        report[f"ratio_ours_do_mpc_{kind}_step_p50"] = ratio
        report[f"speedup_vs_do_mpc_{kind}_step_p50"] = 1.0 / ratio


def format_table(report: dict) -> str:
    """A readable summary of a bench report."""
    lines = [f"CPU: {report['cpu']}   Python {report['python']}   solver: {report['solver']}", ""]
    head = f"{'':<22} {'mean':>8} {'p50':>8} {'p95':>8} {'max':>8}   (ms)"
    lines.append(head)
    for kind in ("dmpc", "cmpc", "cmpc_longitudinal"):
        if kind not in report["runs"]:
            continue
        r = report["runs"][kind]
        name = "CMPC long." if kind == "cmpc_longitudinal" else kind.upper()
        for what in ("solve_ms", "step_ms"):
            s = r[what]
            lines.append(f"{name + ' ' + what[:-3]:<22} {s['mean']:8.2f} {s['p50']:8.2f} {s['p95']:8.2f} {s['max']:8.2f}")
        it = r["iterations"]
        lines.append(f"{name + ' iterations':<22} {it['mean']:8.1f} {it['p50']:8.1f} {it['p95']:8.1f} {it['max']:8.1f}")
    base = report["baselines"].get("cvxpy_clarabel", {})
    for kind in ("dmpc", "cmpc"):
        if kind in base:
            s = base[kind]["step_ms"]
            lines.append(f"{'CVXPY ' + kind.upper() + ' step':<22} {s['mean']:8.2f} {s['p50']:8.2f} {s['p95']:8.2f} {s['max']:8.2f}")
    for name, alt in report.get("alternatives", {}).items():
        if "cmpc" not in alt:
            continue
        for kind in ("dmpc", "cmpc"):
            for what in ("solve_ms", "step_ms"):
                s = alt[kind][what]
                label = f"{name} {kind.upper()} {what[:-3]}"
                lines.append(f"{label:<22} {s['mean']:8.2f} {s['p50']:8.2f} {s['p95']:8.2f} {s['max']:8.2f}")
    lines.append("")
    for name, alt in report.get("alternatives", {}).items():
        if "cmpc" in alt:
            lines.append(
                f"speed-up vs {name} (CMPC p50): step {alt['speedup_cmpc_step_p50']:.2f}x, "
                f"solve {alt['speedup_cmpc_solve_p50']:.2f}x"
            )
    lines.append(f"CMPC/DMPC step p50: {report['ratio_cmpc_dmpc_step_p50']:.2f}    CMPC step p95/p50: {report['cmpc_step_p95_over_p50']:.2f}")
    if "longitudinal_interleaved" in report:
        for name, r in report["longitudinal_interleaved"].items():
            s, v = r["step_ms"], r["solve_ms"]
            lines.append(f"interleaved {name}: step p50 {s['p50']:.2f} p95 {s['p95']:.2f}, "
                         f"solve p50 {v['p50']:.2f} p95 {v['p95']:.2f} ms")
        lines.append(f"CMPC longitudinal/steering-only (interleaved) step p50: "
                     f"{report['ratio_longitudinal_cmpc_step_p50']:.2f}, p95: {report['ratio_longitudinal_cmpc_step_p95']:.2f}; "
                     f"solve p50: {report['ratio_longitudinal_cmpc_solve_p50']:.2f}"
                     + (f"; step CPU time p50: {report['ratio_longitudinal_cmpc_step_cpu_p50']:.2f}"
                        if "ratio_longitudinal_cmpc_step_cpu_p50" in report else ""))
    if "speedup_vs_cvxpy_cmpc_p50" in report:
        lines.append(f"speed-up vs CVXPY+Clarabel (CMPC step p50): {report['speedup_vs_cvxpy_cmpc_p50']:.1f}x")
        if "speedup_vs_cvxpy_cmpc_p50_bracketed" in report:
            br = report["baselines"]["cvxpy_clarabel"]["bracket"]
            lines.append(f"  against the CMPC loops just before and after its replay ({br['cmpc_step_p50_before']:.2f} and "
                         f"{br['cmpc_step_p50_after']:.2f} ms): {report['speedup_vs_cvxpy_cmpc_p50_bracketed']:.1f}x "
                         f"(the host's drift over it, after/before: {report['cmpc_step_p50_drift_over_baseline']:.2f})")
        if "speedup_vs_cvxpy_cmpc_p50_interleaved" in report:
            it = report["baselines"]["cvxpy_clarabel"]["interleaved"]
            lines.append(f"  interleaved in one closed loop (ours {it['cmpc_step_ms']['p50']:.2f} ms, CVXPY "
                         f"{it['cvxpy_step_ms']['p50']:.2f} ms, {it['steps']} steps): "
                         f"{report['speedup_vs_cvxpy_cmpc_p50_interleaved']:.1f}x")
    h = report["scaling"]["horizon"]
    lines.append("CMPC step p50 by horizon stages: " + ", ".join(f"{k}: {v:.2f} ms" for k, v in h.items()))
    c = report["scaling"]["contingencies"]
    lines.append("CMPC step p50 by contingencies: " + ", ".join(f"{k}: {v:.2f} ms" for k, v in c.items()))
    loop = report.get("closed_loop", {}).get("cmpc")
    if loop:
        lines.append(f"CMPC closed loop: {loop['wall_per_simulated_s']:.3f} s wall per simulated s "
                     f"({loop['plant']} plant; the controller {100 * loop['controller_share']:.0f} % of it)")
    pl = report.get("plant", {})
    if "c_step_us" in pl:
        lines.append(f"plant step ({1e3 * pl['dt_s']:.0f} ms, RK4) p50: C {pl['c_step_us']['p50']:.1f} us, "
                     f"numpy {pl['numpy_step_us']['p50']:.1f} us ({pl['ratio_numpy_over_c_p50']:.1f}x)")
    elif pl:
        lines.append(f"plant step: {pl['skipped']}")
    lines += _format_profile(report) + _format_peers(report)
    return "\n".join(lines)


def _format_profile(report: dict) -> list[str]:
    prof = report.get("profile")
    if not prof:
        return []
    from cmpc.mpc.profile import PHASES

    keys = PHASES + ("other", "step") + (("step_cpu",) if all("step_cpu" in p for p in prof.values()) else ())
    lines = ["", "step phases, p50 (ms): " + " ".join(f"{k:>10}" for k in keys)]
    for kind, p in prof.items():
        lines.append(f"{kind.upper():<22} " + " ".join(f"{p[k]:10.3f}" for k in keys))
    return lines


def _format_peers(report: dict) -> list[str]:
    peers = report.get("peers")
    if not peers:
        return []
    lines = ["", f"peers (ms)             {'mean':>8} {'p50':>8} {'p95':>8} {'max':>8}   iterations p50, notes"]
    for kind in ("dmpc", "cmpc"):
        h = peers["hpipm"][kind]
        for label, s, it in (("HPIPM", h["solve_ms"], h["iterations"]), ("ours, same QPs", h["ours"]["solve_ms"], h["ours"]["iterations"])):
            lines.append(f"{label + ' ' + kind.upper() + ' solve':<22} {s['mean']:8.2f} {s['p50']:8.2f} {s['p95']:8.2f} {s['max']:8.2f}   {it['p50']:.0f}")
        lines.append(f"{'':<22} HPIPM vs ours: max |du0| {h['u0_max_abs_diff']:.1e} rad, {h['failures']} failures of {h['instances']}")
    for kind in ("dmpc", "cmpc"):
        d = peers["do_mpc"][kind]
        s = d["step_ms"]
        lines.append(f"{'do-mpc ' + kind.upper() + ' step':<22} {s['mean']:8.1f} {s['p50']:8.1f} {s['p95']:8.1f} {s['max']:8.1f}   "
                     f"{d['iterations']['p50']:.0f}; {d['steps']} steps, {d['failures']} failures, edge excess {d['max_edge_excess_m']:.2f} m")
    for kind in ("dmpc", "cmpc"):
        lines.append(f"{kind.upper()}: ours/HPIPM solve p50 {report[f'ratio_ours_hpipm_{kind}_solve_p50']:.2f}, "
                     f"ours/do-mpc step p50 {report[f'ratio_ours_do_mpc_{kind}_step_p50']:.4f}")
    return lines
