"""The paper's experiments: snow and ice x DMPC and CMPC, and the outcome checks (paper Section IV).

The checks compare measured metrics with the outcome the paper reports; they are evaluated,
never assumed: a run that misses one is reported as failed in ``metrics.json`` and the report.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from cmpc.campaigns.pool import map_in_order
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.loop import simulate
from cmpc.sim.result import SimResult

__all__ = ["Check", "run_key", "run_many", "paper_checks", "iter_checks", "REPRODUCE_RUNS"]

# (built-in scenario, controller) of `cmpc reproduce`, snow first as in the paper.
REPRODUCE_RUNS = (("snow_turn", "dmpc"), ("snow_turn", "cmpc"), ("ice_turn", "dmpc"), ("ice_turn", "cmpc"))


@dataclass(frozen=True)
class Check:
    """One expected outcome and whether the measured metrics meet it.

    Attributes
    ----------
    name : str
        The outcome, as the report lists it.
    passed : bool
        Whether the measured metrics meet it.
    detail : str
        The measured numbers and the threshold.
    """

    name: str
    passed: bool
    detail: str

    def as_dict(self) -> dict:
        """``{"name", "passed", "detail"}`` (as ``metrics.json`` holds it)."""
        return {"name": self.name, "passed": self.passed, "detail": self.detail}


def run_key(scenario_name: str, controller: str) -> str:
    """The ``metrics.json`` key of a run: ``"<scenario>/<controller>"``.

    Parameters
    ----------
    scenario_name : str
        The scenario's name.
    controller : str
        ``"dmpc"`` or ``"cmpc"``.
    """
    return f"{scenario_name}/{controller}"


def _run(args: tuple[Scenario, str]) -> SimResult:
    scenario, kind = args
    return simulate(scenario, kind)


def run_many(
    jobs: Sequence[tuple[Scenario, str]],
    *,
    workers: int | None = None,
    on_done: Callable[[int, SimResult], None] | None = None,
) -> list[SimResult]:
    """Run closed-loop experiments, in parallel processes when ``workers > 1``.

    The processes are a :class:`cmpc.campaigns.pool.LocalPool`, the pool sweeps use. Results
    come back in the order of ``jobs``; ``on_done(index, result)`` is called as each one
    finishes.

    Parameters
    ----------
    jobs : sequence of (Scenario, str)
        The scenario and the controller of each run.
    workers : int, optional
        Processes (default: one per job, at most the number of cores); 1 runs in this process.
    on_done : callable, optional
        Called with the job's index and its result as each run finishes.

    Raises
    ------
    Exception
        The first error of a run (the other runs are stopped).
    """
    jobs = list(jobs)
    if workers is None:
        workers = min(len(jobs), os.cpu_count() or 1)
    results: list[SimResult | None] = [None] * len(jobs)
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            results[i] = _run(job)
            if on_done:
                on_done(i, results[i])
        return results  # type: ignore[return-value]
    return map_in_order(_run, [(job,) for job in jobs], workers, preload=("cmpc.campaigns.reproduce",),
                        key="cmpc-run", on_done=on_done)


def _get(runs: dict, key: str) -> dict | None:
    return runs.get(key)


def paper_checks(runs: dict[str, dict], snow: str = "snow_turn", ice: str = "ice_turn") -> list[Check]:
    """The outcome of the paper's Section IV as checks on measured metrics.

    Snow: both controllers inside the road, DMPC on the centerline, CMPC wide before the turn
    (at least three times DMPC's deviation). Ice: DMPC off the road, CMPC at most 0.3 m beyond
    it and at most a quarter of DMPC's excess. No solver failures.

    Parameters
    ----------
    runs : dict
        Run key (:func:`run_key`) -> metrics.
    snow, ice : str
        The names of the snow and the ice scenario.
    """
    out: list[Check] = []
    sd, sc = _get(runs, run_key(snow, "dmpc")), _get(runs, run_key(snow, "cmpc"))
    idm, icm = _get(runs, run_key(ice, "dmpc")), _get(runs, run_key(ice, "cmpc"))
    if sd and sc:
        for name, m in (("DMPC", sd), ("CMPC", sc)):
            out.append(
                Check(
                    f"snow: {name} completes inside the road",
                    bool(m["completed"] and m["max_edge_excess_m"] <= 0.05),
                    f"completed={m['completed']}, max edge excess {m['max_edge_excess_m']:.3f} m (<= 0.05)",
                )
            )
        out.append(
            Check(
                "snow: DMPC stays close to the centerline",
                sd["max_abs_e_m"] <= 0.25,
                f"max |e| {sd['max_abs_e_m']:.3f} m (<= 0.25)",
            )
        )
        out.append(
            Check(
                "snow: CMPC swings wide before the turn",
                sc["min_e_m"] <= -0.5,
                f"min e {sc['min_e_m']:.3f} m (<= -0.5)",
            )
        )
        ratio = sc["max_abs_e_m"] / max(sd["max_abs_e_m"], 1e-9)
        out.append(
            Check(
                "snow: CMPC deviates at least 3x more than DMPC",
                ratio >= 3.0,
                f"max |e| CMPC/DMPC = {ratio:.1f} (>= 3)",
            )
        )
    if idm and icm:
        out.append(
            Check(
                "ice: DMPC leaves the road",
                idm["max_edge_excess_m"] >= 1.0,
                f"max edge excess {idm['max_edge_excess_m']:.3f} m (>= 1.0)",
            )
        )
        out.append(
            Check(
                "ice: CMPC stays within 0.3 m of the road",
                icm["max_edge_excess_m"] <= 0.3,
                f"max edge excess {icm['max_edge_excess_m']:.3f} m (<= 0.3)",
            )
        )
        out.append(
            Check(
                "ice: CMPC excess at most a quarter of DMPC's",
                icm["max_edge_excess_m"] <= 0.25 * idm["max_edge_excess_m"],
                f"{icm['max_edge_excess_m']:.3f} m vs 0.25 x {idm['max_edge_excess_m']:.3f} m",
            )
        )
    failures = {k: m["solver_failures"] for k, m in runs.items()}
    out.append(
        Check(
            "no solver failures",
            all(v == 0 for v in failures.values()),
            ", ".join(f"{k}: {v}" for k, v in failures.items()),
        )
    )
    return out


def iter_checks(checks: Iterable[Check]) -> list[dict]:
    """The checks as plain dicts (:meth:`Check.as_dict`).

    Parameters
    ----------
    checks : iterable of Check
        The checks.
    """
    return [c.as_dict() for c in checks]
