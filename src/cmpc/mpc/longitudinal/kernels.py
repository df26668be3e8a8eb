"""The longitudinal step's stage models and plan shift, in C where built (docs/design.md, "The
longitudinal step in C").

Every control step linearizes about 100 stages twice (the friction circle's coupling takes a
second linearization at the chord's far end), discretizes them, and shifts four plans. In numpy
that is some hundreds of array operations on arrays of about 100 entries, and their per-call
overhead is most of the time. The optional extension ``cmpc.mpc.longitudinal._longstep``
(``_longstep.c``) runs the same arithmetic in one call each:

- :func:`stage_models`: :func:`cmpc.mpc.longitudinal.model.linearize_long`, the coupling of
  :meth:`cmpc.mpc.longitudinal.predict.LongPredictor.stages` and
  :func:`cmpc.mpc.longitudinal.model.discretize_zoh`;
- :func:`shift_plan`: the interpolation of :meth:`~cmpc.mpc.longitudinal.predict.LongPredictor.shift`.

Where the extension is not built, or with ``CMPC_PURE_NUMPY=1`` (read at import, as for the
steering step's kernels, :mod:`cmpc.mpc.ckernels`), the numpy code runs: :func:`stage_models_numpy`
and :func:`shift_plan_numpy`, against which tests/test_long_step_kernels.py holds the C within
1e-12 on closed-loop stage data.
"""

from __future__ import annotations

import numpy as np

from cmpc.mpc.ckernels import load_extension
from cmpc.mpc.expm import _NONFINITE, _OVERFLOW
from cmpc.mpc.longitudinal.model import (
    _ROLL_SPEED,
    LongDiscreteModel,
    LongLinearModel,
    LongOperatingPoint,
    discretize_zoh,
    linearize_long,
)
from cmpc.physics.tire import _MIN_CAPACITY
from cmpc.physics.vehicle import GRAVITY, KINEMATIC_MIN_DENOM, SLIP_MIN_SPEED, VehicleParams, normal_loads

__all__ = ["available", "assembler", "stage_models", "stage_models_numpy", "shift_plan", "shift_plan_numpy"]


_ext = load_extension("cmpc.mpc.longitudinal._longstep")
_OUT_PER_STAGE = 116  # doubles per stage of the C kernel's output (_longstep.c, stages)
# Where each array starts in that output, per stage: A, B, c, alpha_f0, ja_f, band, r_peak,
# band_slope, Phi, G, cd.
_OUT_OFFSETS = tuple(int(k) for k in np.cumsum([0, 36, 12, 6, 1, 3, 1, 1, 2, 36, 12, 6]))


def available() -> bool:
    """True when the C kernels run (False: the numpy code)."""
    return _ext is not None


def assembler(variables: tuple[str, ...], rows: tuple[str, ...], n_region_rows: int):
    """The C assembly of the tree QP's dynamics and rows (``_longstep.c``, assemble), or None.

    None where the extension is not built, and where the QP's layout is not the one the kernel
    was written for (its variables, rows and sizes are compared here, so that a new row in
    :mod:`cmpc.mpc.longitudinal.qp` falls back to numpy rather than writing the wrong entries).

    Parameters
    ----------
    variables, rows : tuple of str
        ``LONG_VARIABLES`` and ``LONG_ROWS`` of :mod:`cmpc.mpc.longitudinal.qp`.
    n_region_rows : int
        ``N_REGION_ROWS``.
    """
    if _ext is None:
        return None
    sizes, var_idx, row_idx, (slack0, slack_pos0) = _ext.layout()
    v = {name: i for i, name in enumerate(variables)}
    r = {name: i for i, name in enumerate(rows)}
    want_sizes = (8, 6, len(rows), n_region_rows)
    want_vars = (v.get("uy"), v.get("r"), v.get("e"), v.get("ux"), v.get("s"), v.get("delta_prev"),
                 v.get("fxs_prev"), len(variables))
    want_rows = (r.get("yaw_hi"), r.get("rear_hi"), r.get("front_hi"), r.get("edge_hi"), r.get("edge_lo"),
                 r.get("ux_min"), r.get("lead"), r.get("region0"), r.get("friction_hi"), r.get("friction_lo"),
                 r.get("s_obs_pos"), len(rows))
    order = ("yaw_hi", "yaw_lo", "rear_hi", "rear_lo", "front_hi", "front_lo")  # written as pairs
    pairs = all(r.get(a) is not None and r.get(a) + 1 == r.get(b) for a, b in zip(order[::2], order[1::2]))
    regions = all(r.get(f"region{i}") == r.get("region0", -99) + i for i in range(n_region_rows))
    slacks = ("s_stab", "s_env", "s_tire", "s_obs")  # written by index from the first (held at 0)
    held = all(v.get(name) == slack0 + k and r.get(f"{name}_pos") == slack_pos0 + k for k, name in enumerate(slacks))
    if (sizes, var_idx, row_idx) != (want_sizes, want_vars, want_rows) or not (pairs and regions and held):
        return None
    return _ext.assemble


def _params_vector(params: VehicleParams, brake_front_fraction: float, band_fraction: float) -> np.ndarray:
    """The C kernel's parameters, in the order of its enum (``_longstep.c``)."""
    fzf, fzr = normal_loads(params)
    return np.array([
        params.a, params.b, params.mass, params.yaw_inertia, params.cf, params.cr, float(fzf), float(fzr),
        1.0 - (1.0 - band_fraction) ** (1.0 / 3.0), KINEMATIC_MIN_DENOM, SLIP_MIN_SPEED, _MIN_CAPACITY,
        brake_front_fraction, params.drag_coeff, params.rolling_resistance, _ROLL_SPEED, GRAVITY,
    ], dtype=float)


def stage_models_numpy(op: LongOperatingPoint, params: VehicleParams, *, brake_front_fraction: float,
                       band_fraction: float, dt: np.ndarray, fxs_limits: tuple[np.ndarray, np.ndarray] | None):
    """The stages' continuous and discrete models, and the bands' slopes in the force, in numpy.

    Parameters
    ----------
    op : LongOperatingPoint
        Every stage's operating point, shape (n, ...).
    params : VehicleParams
    brake_front_fraction, band_fraction : float
        As in :func:`cmpc.mpc.longitudinal.model.linearize_long`.
    dt : ndarray, shape (n,)
        Each stage's length [s].
    fxs_limits : (ndarray, ndarray) or None
        Each stage's force limits ``fx / (m g)`` on the braking and the drive side, the chord's
        far ends (``LongitudinalConfig.friction_coupling``); None: the bands are frozen at the
        operating force.

    Returns
    -------
    (LongLinearModel, LongDiscreteModel, ndarray or None)
        The models (with the coupling, ``B`` and ``c`` include the lateral forces' chord) and
        ``band_slope`` (n, 2): the front band's and the rear peak's slopes in ``fx / (m g)``.
    """
    lin = linearize_long(op, params, brake_front_fraction=brake_front_fraction, band_fraction=band_fraction)
    band_slope = None
    if fxs_limits is not None:
        # The bands are concave in the force (sqrt((mu Fz)^2 - Fx^2), largest at Fx = 0): their
        # chord from the operating force to the trajectory's force limit on the same side
        # (braking or drive) is below them over that range, so the row never promises lateral
        # capacity that more of the same force would not leave; at Fx = 0, the tangent.
        mg = params.mass * GRAVITY
        lo, hi = fxs_limits
        fxs_op = op.fx / mg
        limit = np.where(fxs_op < 0.0, lo, hi)
        # At zero force, or within 1e-3 g of the limit: a difference of 1e-3 g toward zero.
        target = np.where(np.abs(fxs_op) < 1e-3, fxs_op + 1e-4,
                          np.where(np.abs(limit - fxs_op) < 1e-3, fxs_op - np.sign(fxs_op) * 1e-3, limit))
        moved = linearize_long(LongOperatingPoint(op.x, op.delta, target * mg, op.kappa, op.kappa_slope, op.mu),
                               params, brake_front_fraction=brake_front_fraction, band_fraction=band_fraction)
        step = target - fxs_op
        band_slope = np.stack(((moved.alpha_f_band - lin.alpha_f_band) / step,
                               (moved.alpha_r_peak - lin.alpha_r_peak) / step), axis=-1)
        # The lateral forces' chord in the force too: the yaw and lateral rows of f(x, u).
        u_op = np.stack((op.delta, fxs_op), axis=-1)
        f_lin = lin.c + np.einsum("nij,nj->ni", lin.A, op.x) + np.einsum("nij,nj->ni", lin.B, u_op)
        f_mov = moved.c + np.einsum("nij,nj->ni", moved.A, op.x) + np.einsum("nij,nj->ni", moved.B, u_op)
        lat = (f_mov[:, :2] - f_lin[:, :2]) / step[:, None]
        B = lin.B.copy()
        B[:, :2, 1] += lat
        c = lin.c.copy()
        c[:, :2] -= lat * fxs_op[:, None]
        lin = LongLinearModel(A=lin.A, B=B, c=c, alpha_f0=lin.alpha_f0, ja_f=lin.ja_f,
                              alpha_f_band=lin.alpha_f_band, alpha_r_peak=lin.alpha_r_peak)
    return lin, discretize_zoh(lin, dt), band_slope


def stage_models(op: LongOperatingPoint, params: VehicleParams, *, brake_front_fraction: float,
                 band_fraction: float, dt: np.ndarray, fxs_limits: tuple[np.ndarray, np.ndarray] | None,
                 batch: tuple[int, int] | None = None):
    """:func:`stage_models_numpy` in one C call where the extension is built.

    Parameters
    ----------
    op, params, brake_front_fraction, band_fraction, dt, fxs_limits
        As in :func:`stage_models_numpy`.
    batch : (int, int), optional
        ``(M, N)`` with ``M N = n``: every array is returned with its stage axis split in two
        (trajectories, stages), ``(M, N, ...)``.

    Returns
    -------
    (LongLinearModel, LongDiscreteModel, ndarray or None)
        As :func:`stage_models_numpy`; the arrays are views of one buffer.

    Raises
    ------
    ValueError
        If a stage's augmented matrix holds NaN or inf, or its norm overflows.
    """
    if _ext is None:
        lin, disc, slope = stage_models_numpy(op, params, brake_front_fraction=brake_front_fraction,
                                              band_fraction=band_fraction, dt=dt, fxs_limits=fxs_limits)
        if batch is None:
            return lin, disc, slope
        split = lambda a: a.reshape(tuple(batch) + a.shape[1:])  # noqa: E731
        return (LongLinearModel(*(split(getattr(lin, f)) for f in LongLinearModel.__dataclass_fields__)),
                LongDiscreteModel(*(split(getattr(disc, f)) for f in LongDiscreteModel.__dataclass_fields__)),
                None if slope is None else split(slope))
    n = op.x.shape[0]
    f64 = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
    lo, hi = (np.zeros(n), np.zeros(n)) if fxs_limits is None else (f64(fxs_limits[0]), f64(fxs_limits[1]))
    out = np.empty(_OUT_PER_STAGE * n)
    code = _ext.stages(f64(op.x), f64(op.delta), f64(op.fx), f64(op.kappa), f64(op.kappa_slope), f64(op.mu), lo, hi,
                       f64(dt), _params_vector(params, brake_front_fraction, band_fraction), out,
                       0 if fxs_limits is None else 1)
    if code:
        raise ValueError(_NONFINITE if code == 1 else _OVERFLOW)
    at = [k * n for k in _OUT_OFFSETS]
    lead = (n,) if batch is None else tuple(batch)
    part = lambda i, shape: out[at[i]:at[i + 1]].reshape(lead + shape)  # noqa: E731
    lin = LongLinearModel(A=part(0, (6, 6)), B=part(1, (6, 2)), c=part(2, (6,)), alpha_f0=part(3, ()),
                          ja_f=part(4, (3,)), alpha_f_band=part(5, ()), alpha_r_peak=part(6, ()))
    disc = LongDiscreteModel(Phi=part(8, (6, 6)), G=part(9, (6, 2)), cd=part(10, (6,)))
    return lin, disc, None if fxs_limits is None else part(7, (2,))


def shift_plan_numpy(tau: np.ndarray, t: np.ndarray, x: np.ndarray, ux: np.ndarray, s: np.ndarray,
                     delta: np.ndarray, fx: np.ndarray, state: np.ndarray):
    """A plan re-sampled at ``tau`` (interpolated in time; held past its end), in numpy.

    Node 0 becomes the measured state; the progress is moved to start at the measured one and
    continues at the last planned speed past the plan's end.

    Parameters
    ----------
    tau : ndarray, shape (n,)
        The new node times on the plan's clock [s].
    t : ndarray, shape (nt,)
        The plan's node times [s].
    x, ux, s : ndarray, shapes (nt, 4), (nt,), (nt,)
        The plan's lateral states, speed and progress at its nodes.
    delta, fx : ndarray, shape (nt - 1,)
        Its steer and force per stage.
    state : ndarray, shape (6,)
        Measured plant state ``[s, e, dpsi, ux, uy, r]``.

    Returns
    -------
    x, ux, s, delta, fx : ndarray
        Shapes (n, 4), (n,), (n,), (n - 1,), (n - 1,).
    """
    x_out = np.column_stack([np.interp(tau, t, x[:, i]) for i in range(4)])
    x_out[0] = (state[4], state[5], state[2], state[1])
    ux_out = np.interp(tau, t, ux)
    ux_out[0] = state[3]
    s_out = np.interp(tau, t, s)
    beyond = tau > t[-1]
    if np.any(beyond):
        s_out[beyond] = s[-1] + (tau[beyond] - t[-1]) * max(float(ux[-1]), 0.0)
    s_out = s_out + (float(state[0]) - s_out[0])
    return x_out, ux_out, s_out, np.interp(tau[:-1], t[:-1], delta), np.interp(tau[:-1], t[:-1], fx)


def shift_plan(tau: np.ndarray, t: np.ndarray, x: np.ndarray, ux: np.ndarray, s: np.ndarray,
               delta: np.ndarray, fx: np.ndarray, state: np.ndarray):
    """:func:`shift_plan_numpy` in one C call where the extension is built.

    Parameters
    ----------
    tau, t, x, ux, s, delta, fx, state
        As in :func:`shift_plan_numpy`.

    Returns
    -------
    x, ux, s, delta, fx : ndarray
        As :func:`shift_plan_numpy`.
    """
    if _ext is None:
        return shift_plan_numpy(tau, t, x, ux, s, delta, fx, state)
    n = tau.shape[0]
    f64 = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
    out = (np.empty((n, 4)), np.empty(n), np.empty(n), np.empty(n - 1), np.empty(n - 1))
    _ext.shift(f64(tau), f64(t), f64(x), f64(ux), f64(s), f64(delta), f64(fx), f64(state), *out)
    return out
