"""``cmpc bench --peers``: HPIPM and do-mpc measured in the same process as cmpc.

* HPIPM (:mod:`cmpc.bench.hpipm_peer`): the closed-loop QPs the bench recorded, each solved by
  cmpc's own backend and by HPIPM one after the other; the times are those of the two solve
  calls on the same instances, each solution is checked against ours (``u_0`` and objective).
* do-mpc (:mod:`cmpc.bench.do_mpc_peer`): its multi-stage NMPC in closed loop on the iced turn,
  for time and outcome.

Both need the optional extra ``peers``; :func:`require_peers` says so when it is missing.
"""

from __future__ import annotations

import numpy as np

from cmpc.sim.metrics import stats
from cmpc.solvers import make_backend

__all__ = ["require_peers", "hpipm_peer_report", "do_mpc_peer_report"]


def require_peers() -> None:
    """Raise ImportError (naming the extra ``peers``) unless casadi with HPIPM and do-mpc import."""
    from cmpc.bench.do_mpc_peer import require_do_mpc
    from cmpc.bench.hpipm_peer import require_casadi

    require_casadi()
    require_do_mpc()


def hpipm_peer_report(ctrl, records, backend: str, n: int) -> dict:
    """Solve recorded QPs with our backend and with HPIPM; times, iterations and agreement.

    Parameters
    ----------
    ctrl : CMPCController
        The controller whose QP assembler made the records.
    records : list
        ``(x0, delta_prev, stages, prox_ref)`` of closed-loop steps (the bench's recorder).
    backend : str
        Our backend to compare (the bench's).
    n : int
        Use the first ``n`` records.

    Returns
    -------
    dict
        ``solve_ms`` (HPIPM's solve call), ``hpipm_internal_ms`` (HPIPM's own time as casadi
        reports it), ``gather_ms`` (mapping the tree to the stage-wise arrays, not in
        ``solve_ms``), ``iterations``, ``ours`` (our ``solve_ms`` and ``iterations`` on the same
        instances), ``u0_max_abs_diff`` [rad], ``objective_max_rel_diff``, ``failures`` and
        ``statuses`` (count per status), ``instances``.
    """
    from cmpc.bench.hpipm_peer import HpipmPeer

    qp = ctrl.qp
    peer = HpipmPeer(qp.structure)
    ours = make_backend(backend, settings=ctrl.config.backend_settings)
    first = True
    t_h, t_in, t_g, it_h, t_o, it_o, du, dobj = [], [], [], [], [], [], [], []
    statuses: dict[str, int] = {}
    for x0, dprev, stages, ref in records[:n]:
        tree = qp.tree(x0, dprev, stages, ref)
        flat = tree.flat()
        if first:
            ours.setup(flat)
            first = False
        else:
            ours.update(flat)
        r = ours.solve()
        h = peer.solve(tree)
        st = h.result.status.value
        statuses[st] = statuses.get(st, 0) + 1
        t_h.append(h.result.solve_time * 1e3)
        t_g.append(h.gather_time * 1e3)
        it_h.append(h.result.iterations)
        stats_ = peer.solver.stats()
        t_in.append(float(stats_.get("t_wall_solver", np.nan)) * 1e3)
        t_o.append(r.solve_time * 1e3)
        it_o.append(r.iterations)
        if r.status.ok and h.result.status.ok:
            du.append(abs(float(r.z[0]) - float(h.result.z[0])))  # the flat layout starts with u_0
            dobj.append(abs(h.result.objective - r.objective) / max(1.0, abs(r.objective)))
    failures = sum(v for k, v in statuses.items() if k != "solved")
    return {
        "solve_ms": stats(np.asarray(t_h)),
        "hpipm_internal_ms": stats(np.asarray(t_in)),
        "gather_ms": stats(np.asarray(t_g)),
        "iterations": stats(np.asarray(it_h, dtype=float)),
        "ours": {"solve_ms": stats(np.asarray(t_o)), "iterations": stats(np.asarray(it_o, dtype=float))},
        "u0_max_abs_diff": float(max(du)) if du else float("nan"),
        "objective_max_rel_diff": float(max(dobj)) if dobj else float("nan"),
        "failures": int(failures),
        "statuses": statuses,
        "instances": len(t_h),
        "dims": {"nx": peer.map.nx[1], "nu": peer.map.nu[1], "ng": peer.map.ng[1], "stages": len(peer.map.nx) - 1},
    }


def do_mpc_peer_report(
    scenario, kind: str, max_steps: int | None, s_start: float, period: float, s_end: float | None = None
) -> dict:
    """The do-mpc peer in closed loop: step times, IPOPT iterations, failures, outcome.

    Parameters
    ----------
    scenario : Scenario
    kind : {"dmpc", "cmpc"}
    max_steps : int or None
        Stop after this many control steps (None: the end of the path).
    s_start : float
        Where the car starts [m].
    period : float
        The peer's control period [s].
    s_end : float, optional
        Where the run ends [m] (None: the end of the path).

    Returns
    -------
    dict
        ``step_ms``, ``iterations``, ``steps``, ``failures``, ``statuses``, ``completed``,
        ``max_edge_excess_m``, ``max_abs_e_m``, ``min_e_m``, ``t_step`` (its uniform stage),
        ``period``, ``s_start``.
    """
    from cmpc.bench.do_mpc_peer import run_do_mpc

    run = run_do_mpc(scenario, kind, s_start=s_start, s_end=s_end, max_steps=max_steps, period=period)
    return {
        "step_ms": stats(run.step_ms),
        "iterations": stats(run.iterations.astype(float)),
        "steps": run.steps,
        "failures": run.failures,
        "statuses": run.statuses,
        "completed": run.completed,
        "max_edge_excess_m": run.max_edge_excess_m,
        "max_abs_e_m": run.max_abs_e_m,
        "min_e_m": run.min_e_m,
        "t_step": run.t_step,
        "period": run.period,
        "s_start": s_start,
        "s_end": s_end,
    }
