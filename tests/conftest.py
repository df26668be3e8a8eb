"""Shared fixtures: the installed QP backends (each with its own tolerance), the stored QP
instances, and builders of hand-made QP stage data.

Tolerances were measured on ``tests/data/qp_instances.npz`` (24 closed-loop QPs, see
``tests/data/make_qp_instances.py``) against Clarabel at ``eps = 1e-10``; the numbers are in the
comments of :data:`TOLERANCES`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import os

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import settings as hypothesis_settings

from cmpc.mpc.ltv import OperatingPoint, discretize, linearize
from cmpc.config.controller import Horizon
from cmpc.mpc.qp import StageData
from cmpc.solvers.forms import QPData
from cmpc.solvers import BackendSettings, available_backends, make_backend
from cmpc.physics.vehicle import VehicleParams

# Property tests draw the same examples on every run (a test that passes on one machine passes
# on all with the same locked versions); HYPOTHESIS_PROFILE=explore draws new ones, to look for
# bugs rather than to gate a change.
hypothesis_settings.register_profile("repeatable", derandomize=True, database=None)
hypothesis_settings.register_profile("explore", derandomize=False)
hypothesis_settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

DATA = Path(__file__).parent / "data"
INSTANCES_FILE = DATA / "qp_instances.npz"

# Objectives of converged closed-loop steps go down to ~1e-12 (nothing left to correct); there
# an absolute error of ~1e-8 (primal tolerance x multipliers of order 1) is all a solver can do,
# so objective errors are relative to max(|J_ref|, OBJ_FLOOR).
OBJ_FLOOR = 1e-2


@dataclass(frozen=True)
class BackendTolerance:
    """What a backend is held to on the stored instances.

    Attributes
    ----------
    settings : BackendSettings or None
        Settings the tests use; None: the backend's own default (what ``make_backend(name)``
        gives).
    u0 : float
        Largest ``|u0 - u0_ref|`` [rad].
    objective : float
        Largest ``|J - J_ref| / max(|J_ref|, OBJ_FLOOR)``.
    kkt : float
        Largest scaled KKT residual (stationarity and complementarity divided by
        ``1 + max|q| + max|y|``).
    primal : float
        Largest absolute primal residual (equalities, inequalities, bounds).
    always_converges : bool
        Must report SOLVED on every stored instance. If False, the backend may report a failure
        status (never a wrong SOLVED): the controller falls back on it.
    """

    settings: BackendSettings | None
    u0: float
    objective: float
    kkt: float
    primal: float = 1e-7
    always_converges: bool = True
    slow: bool = False


TOLERANCES: dict[str, BackendTolerance] = {
    # PIQP at the controller's settings (BackendSettings(): eps_abs 1e-8, eps_rel 1e-9): measured
    # u0 error <= 6.9e-8 rad, objective <= 6.6e-7 (on the instance whose objective is 1.9e-12;
    # <= 1e-9 elsewhere), 10-22 iterations, scaled KKT <= 1.9e-10, primal <= 2.1e-11.
    "piqp": BackendTolerance(BackendSettings(), u0=1e-5, objective=1e-6, kkt=1e-8),
    # Clarabel at the controller's settings is not enough on the cold-start CMPC QP
    # (snow_turn/cmpc step 0): it creeps along a flat face with tiny steps for ~55 iterations
    # and stops on the 1e-8 gap with u0 off by 8.1e-6 rad and the objective 1.7e-5 (relative)
    # high; on an earlier version of that QP by 1.2e-4 rad. All other instances: <= 1.4e-8 rad.
    # At eps 1e-9 (used here): u0 <= 1.4e-6 rad, objective <= 2.2e-7, 12-59 iterations, scaled
    # KKT <= 1.2e-11.
    "clarabel": BackendTolerance(
        BackendSettings(eps_abs=1e-9, eps_rel=1e-9), u0=1e-5, objective=1e-6, kkt=1e-8
    ),
    # OSQP (ADMM) with its backend default (eps 1e-7, 20000 iterations, polishing) does not
    # converge on 10 of the 24 instances (MAX_ITERATIONS on most CMPC ones and two ice/DMPC
    # ones). Tried eps 1e-4..1e-7, rho 0.01..1, scaling 50, alpha 1, no dual-gap check: where it
    # reports SOLVED on all 24 (eps 1e-4) u0 is off by up to 9e-3 rad. Where it reports SOLVED
    # at the default: u0 <= 2.3e-5 rad, objective <= 8.9e-6, primal <= 3.2e-7, scaled KKT
    # <= 9.2e-8; 250-14775 iterations, 0.1-2.5 s a solve (so its tests are slow).
    "osqp": BackendTolerance(
        None, u0=1e-4, objective=2e-5, kkt=1e-6, primal=1e-6, always_converges=False, slow=True
    ),
}
DEFAULT_TOLERANCE = BackendTolerance(BackendSettings(), u0=1e-5, objective=1e-6, kkt=1e-8)


def tolerance_for(name: str) -> BackendTolerance:
    return TOLERANCES.get(name, DEFAULT_TOLERANCE)


def _flat_backends() -> list[str]:
    """Installed backends that solve any QPData (the tree backend solves ContingencyQP's QPs only;
    tests/test_treeqp.py covers it)."""
    return [n for n in available_backends() if not getattr(make_backend(n), "structured", False)]


def _backend_params():
    out = []
    for name in _flat_backends():
        marks = (pytest.mark.slow,) if tolerance_for(name).slow else ()
        out.append(pytest.param(name, marks=marks, id=name))
    return out


@pytest.fixture(params=_backend_params())
def backend_name(request) -> str:
    """Every installed QP backend (OSQP's tests are slow: it takes seconds on these QPs)."""
    return request.param


@pytest.fixture
def backend_tol(backend_name) -> BackendTolerance:
    return tolerance_for(backend_name)


@pytest.fixture
def new_backend(backend_name, backend_tol):
    """Factory of fresh backends of ``backend_name`` with the tested settings."""

    def make():
        if backend_tol.settings is None:
            return make_backend(backend_name)
        return make_backend(backend_name, settings=backend_tol.settings)

    return make


# ---------------------------------------------------------------------------- stored instances
@dataclass(frozen=True)
class Instance:
    """One stored closed-loop QP with its reference solution (Clarabel, eps 1e-10)."""

    run: str  # "<scenario>/<controller>"
    step: int
    t: float  # [s]
    n_traj: int
    delta_prev: float  # [rad]
    x0: np.ndarray  # (4,)
    qp: QPData
    z_ref: np.ndarray
    obj_ref: float
    slack_env_max: float
    slack_stab_max: float

    @property
    def label(self) -> str:
        return f"{self.run}@{self.step}"


def _csc(d, key: str) -> sp.csc_matrix:
    shape = tuple(int(v) for v in d[key + "_shape"])
    return sp.csc_matrix((d[key + "_data"], d[key + "_indices"], d[key + "_indptr"]), shape=shape)


def load_instances(path: Path = INSTANCES_FILE) -> list[Instance]:
    with np.load(path, allow_pickle=False) as d:
        out = []
        for i in range(len(d["run"])):
            p = f"i{i}_"
            qp = QPData(
                P=_csc(d, p + "P"), q=d[p + "q"], A=_csc(d, p + "A"), b=d[p + "b"], G=_csc(d, p + "G"),
                h_l=d[p + "h_l"], h_u=d[p + "h_u"], x_l=d[p + "x_l"], x_u=d[p + "x_u"],
            )
            out.append(
                Instance(
                    run=str(d["run"][i]), step=int(d["step"][i]), t=float(d["t"][i]),
                    n_traj=int(d["n_traj"][i]), delta_prev=float(d["delta_prev"][i]), x0=d[p + "x0"],
                    qp=qp, z_ref=d[p + "z_ref"], obj_ref=float(d["obj_ref"][i]),
                    slack_env_max=float(d["slack_env_max"][i]),
                    slack_stab_max=float(d["slack_stab_max"][i]),
                )
            )
    return out


@pytest.fixture(scope="session")
def qp_instances() -> list[Instance]:
    return load_instances()


# ---------------------------------------------------------------------------- hand-made stages
def make_stages(
    horizon: Horizon,
    params: VehicleParams,
    *,
    mu: float,
    kappa: float = 0.0,
    ux: float = 5.0,
    left_edge: float = 3.0,
    right_edge: float = -3.0,
) -> StageData:
    """Stage data of one trajectory linearized about driving straight at the path (x = 0, delta = 0).

    The operating point has zero slip, so the tire model is the linear one of stiffness C and
    the envelopes are those of ``mu``; ``kappa`` is a constant path curvature [1/m].
    """
    n = horizon.n
    op = OperatingPoint(
        x=np.zeros((n, 4)), delta=np.zeros(n), ux=np.full(n, ux), kappa=np.full(n, kappa),
        fx=np.zeros(n), mu=np.full(n, mu),
    )
    lin = linearize(op, params)
    disc = discretize(lin, horizon)
    half = 0.5 * params.width
    return StageData(
        disc=disc, lin=lin, ux=np.full(n, ux), mu=np.full(n, mu),
        e_lo=np.full(n, right_edge + half), e_hi=np.full(n, left_edge - half),
    )


@pytest.fixture
def stage_builder():
    """:func:`make_stages` as a fixture (tests do not import conftest)."""
    return make_stages


@pytest.fixture(scope="session")
def ref_settings() -> BackendSettings:
    """Tight settings for hand-made QPs solved in structure tests."""
    return BackendSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500)


def rel_obj_error(obj: float, ref: float) -> float:
    return abs(obj - ref) / max(abs(ref), OBJ_FLOOR)


@pytest.fixture(scope="session")
def obj_error():
    return rel_obj_error



# ----------------------------------------------------------------------------- scheduling
# `make test` runs `pytest -n auto --dist loadgroup --no-loadscope-reorder`: a test is a work unit
# of its own unless it shares a module- or class-scoped fixture (or its module sets
# ONE_WORKER = True), whose module then goes to one worker whole (the fixture is computed once). The work units are queued slow modules first, so
# that the minutes-long closed loops start at once and the quick tests fill the gaps around
# them; by default xdist queues the units with the most tests first, which left one worker
# alone with the long loops at the end.
_SHARED_SCOPES = {"module", "class", "package"}
# The modules of the longest single tests (the 5 km soak, the CommonRoad reference experiments,
# the iced turn's robustness corners): queued before the other slow ones.
_LONGEST = ("tests/test_soak.py", "tests/test_commonroad.py", "tests/test_reproduce.py")


def _shares_a_fixture(item: pytest.Item) -> bool:
    if getattr(getattr(item, "module", None), "ONE_WORKER", False):  # the module's tests share state
        return True
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(d.scope in _SHARED_SCOPES for defs in info.name2fixturedefs.values() for d in defs)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    modules: dict[str, list[pytest.Item]] = {}
    for item in items:
        modules.setdefault(item.nodeid.split("::", 1)[0], []).append(item)
    grouping = config.pluginmanager.hasplugin("xdist")  # the mark is xdist's
    for path, group in modules.items():
        if grouping and any(_shares_a_fixture(item) for item in group):
            for item in group:
                item.add_marker(pytest.mark.xdist_group(path))
    slow = {path for path, group in modules.items() if any(item.get_closest_marker("slow") for item in group)}

    def rank(path: str) -> int:  # the longest first (measured: 2-4 min each), the other slow ones, the rest
        return 0 if path in _LONGEST else 1 if path in slow else 2

    # Stable: each module stays contiguous and in its order.
    items[:] = [item for path in sorted(modules, key=rank) for item in modules[path]]
