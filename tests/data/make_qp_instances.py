"""Regenerate ``tests/data/qp_instances.npz``: QPs captured from the four closed-loop runs.

Run from the repository root (about a minute on a 2-core machine)::

    PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python tests/data/make_qp_instances.py

It runs ``simulate(reference_turn(ice=...), kind)`` for snow/ice x dmpc/cmpc with
``ContingencyQP.update`` wrapped so that the QP of every control step is recorded (the last
update of a step: the first step makes ``init_iterations`` of them), keeps a handful of steps per
run (fixed times spread over the run, plus the steps whose plans carry the largest environment
and stability slacks, which on ice are inside the turn), and solves each kept QP with Clarabel at
tight tolerance (``eps_abs = eps_rel = 1e-10``) for the reference solution.

Layout of the file (one compressed ``.npz``, no pickles). Instance ``i`` has the keys
``i{i}_<name>`` for ``q b h_l h_u x_l x_u x0 z_ref`` (dense vectors) and
``i{i}_<M>_data``, ``i{i}_<M>_indices``, ``i{i}_<M>_indptr``, ``i{i}_<M>_shape`` for
``M in (P, A, G)`` (CSC, explicit zeros kept: the pattern is the QP's fixed pattern). Per
instance arrays: ``run`` (e.g. ``"ice_turn/cmpc"``), ``step``, ``t`` [s], ``n_traj``,
``delta_prev`` [rad], ``obj_ref`` (``1/2 z'Pz + q'z`` at ``z_ref``), ``slack_env_max`` and
``slack_stab_max`` of the reference solution.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: the shared QP checks
from qp_checks import assert_optimal  # noqa: E402

from cmpc.mpc.controller import CMPCController
from cmpc.mpc.qp import ContingencyQP
from cmpc.solvers.forms import QPData
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate
from cmpc.solvers import BackendSettings, make_backend

OUT = Path(__file__).with_name("qp_instances.npz")
RUNS = [(ice, kind) for ice in (False, True) for kind in ("dmpc", "cmpc")]
# [s] Snow: first step, approach (CMPC swings wide), in the turn, exit. Ice: the runs equal the
# snow runs until the car reaches the ice (s = 48 m, t = 9.6 s), so other times there.
FIXED_TIMES = {False: (0.0, 8.0, 12.0, 20.0), True: (4.0, 10.5, 12.5, 22.0)}
N_SLACK = 2  # extra steps per run: largest slack in the plans
MIN_GAP = 25  # [steps] between two kept steps (0.5 s)
REFERENCE = BackendSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500)


def _copy(qp: QPData) -> QPData:
    return QPData(
        P=qp.P.copy(), q=qp.q.copy(), A=qp.A.copy(), b=qp.b.copy(), G=qp.G.copy(),
        h_l=qp.h_l.copy(), h_u=qp.h_u.copy(), x_l=qp.x_l.copy(), x_u=qp.x_u.copy(),
    )


def record_run(ice: bool, kind: str):
    """Closed-loop run with every step's QP recorded.

    Returns ``(result, {step: (qp, x0, delta_prev, tree)}, the ContingencyQP)``.
    """
    recorded: dict[int, tuple[QPData, np.ndarray, float, object]] = {}
    counter = {"step": -1}
    owner: list[ContingencyQP] = []
    orig_update = ContingencyQP.update
    orig_step = CMPCController.step

    def update(self, x0, delta_prev, stages):
        qp = orig_update(self, x0, delta_prev, stages)
        if not owner:
            owner.append(self)
        recorded[counter["step"]] = (_copy(qp), np.array(x0, dtype=float), float(delta_prev), qp.tree)
        return qp

    def step(self, *args, **kwargs):
        counter["step"] += 1
        return orig_step(self, *args, **kwargs)

    ContingencyQP.update = update
    CMPCController.step = step
    try:
        result = simulate(reference_turn(ice=ice), kind)
    finally:
        ContingencyQP.update = orig_update
        CMPCController.step = orig_step
    return result, recorded, owner[0]


def choose_steps(result, ice: bool) -> list[int]:
    """Steps to keep: the fixed times, then the steps whose plans pay the most for slack."""
    steps = []
    for t in FIXED_TIMES[ice]:
        k = int(np.argmin(np.abs(result.t_ctrl - t)))
        if k not in steps:
            steps.append(k)
    score = 500.0 * result.slack_env_max + 50.0 * result.slack_stab_max  # paper W (5b)
    extra = 0
    for k in np.argsort(-score):
        if extra >= N_SLACK or score[k] <= 0:
            break
        if all(abs(int(k) - s) >= MIN_GAP for s in steps):
            steps.append(int(k))
            extra += 1
    return sorted(steps)


def main() -> int:
    ref = make_backend("clarabel", settings=REFERENCE)
    arrays: dict[str, np.ndarray] = {}
    meta = {k: [] for k in ("run", "step", "t", "n_traj", "delta_prev", "obj_ref", "slack_env_max", "slack_stab_max")}
    i = 0
    for ice, kind in RUNS:
        t0 = time.perf_counter()
        result, recorded, cqp = record_run(ice, kind)
        name = f"{result.scenario}/{kind}"
        steps = choose_steps(result, ice)
        for k in steps:
            qp, x0, delta_prev, tree = recorded[k]
            ref.setup(qp)
            res = ref.solve()
            if not res.status.ok:
                raise RuntimeError(f"reference solve failed on {name} step {k}: {res.status} {res.message}")
            # Store only a certified optimum (KKT residuals), not merely where Clarabel stopped;
            # tests/test_solvers.py also checks that its u0 is the unique optimal one.
            assert_optimal(qp, res, label=f"{name}@{k}")
            z = res.z
            sol = cqp.unpack(z, tree)
            p = f"i{i}_"
            for m in ("P", "A", "G"):
                mat = getattr(qp, m)
                arrays[p + m + "_data"] = mat.data
                arrays[p + m + "_indices"] = mat.indices.astype(np.int32)
                arrays[p + m + "_indptr"] = mat.indptr.astype(np.int32)
                arrays[p + m + "_shape"] = np.array(mat.shape, dtype=np.int64)
            for v in ("q", "b", "h_l", "h_u", "x_l", "x_u"):
                arrays[p + v] = getattr(qp, v)
            arrays[p + "x0"] = x0
            arrays[p + "z_ref"] = z
            meta["run"].append(name)
            meta["step"].append(k)
            meta["t"].append(float(result.t_ctrl[k]))
            meta["n_traj"].append(cqp.n_traj)
            meta["delta_prev"].append(delta_prev)
            meta["obj_ref"].append(res.objective)
            meta["slack_env_max"].append(float(np.max(sol["slack_env"])))
            meta["slack_stab_max"].append(float(np.max(sol["slack_stab"])))
            print(
                f"{name:16s} step {k:5d} t = {result.t_ctrl[k]:6.2f} s  iters {res.iterations:3d}  "
                f"u0 = {z[0]:+.6f}  obj = {res.objective:.6e}  env slack {meta['slack_env_max'][-1]:.3g}"
            )
            i += 1
        print(f"{name}: {len(steps)} instances, run took {time.perf_counter() - t0:.1f} s")
    for k, v in meta.items():
        arrays[k] = np.asarray(v)
    np.savez_compressed(OUT, **arrays)
    print(f"wrote {OUT} ({OUT.stat().st_size / 1e6:.2f} MB, {i} instances)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
