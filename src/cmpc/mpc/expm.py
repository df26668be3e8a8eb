"""Batched matrix exponential for many small matrices at once.

``scipy.linalg.expm`` accepts a stack but loops over it in Python (about 25 us a matrix); the
control loop needs 50-200 exponentials of 7 x 7 matrices every 20 ms. This is scaling and
squaring with the degree-18 Taylor polynomial, vectorized over the stack, each matrix scaled by
its own power of two.

Why Taylor and not the degree-13 Pade approximant of Higham (SIAM J. Matrix Anal. Appl. 26(4),
2005) used before: both are accurate to double precision below their thresholds (backward error
<= 2^-53), but Pade needs a linear solve per matrix. On a stack of 100 7 x 7 matrices numpy's
batched solve alone took 120 us, 45 % of the whole exponential, while a matrix product takes
5 us; degree-18 Taylor in Paterson-Stockmeyer form costs 7 products and no solve, and its smaller
threshold (1.09 against 5.37) costs at most three more squarings.

Where the optional C extension ``cmpc.mpc._expm`` is built, the same algorithm runs there, one
matrix at a time (``_expm.c``): on 100 7 x 7 matrices numpy spends most of its time in the
overhead of its thirty-odd array operations. Both give the exponential to double precision;
:func:`expm_batched_numpy` is the pure-numpy path. The discretization of the control step
(:func:`cmpc.mpc.ltv.discretize`) calls the same C code through ``cmpc.mpc._step``, with a
product that skips the augmented matrices' structural zeros (the same bits, ``_expm.c``).
"""

from __future__ import annotations

import ctypes
import importlib.util
import math

import numpy as np

__all__ = ["expm_batched", "expm_batched_numpy"]

# Largest 1-norm for which the degree-18 Taylor polynomial T(A) has relative backward error
# ||E||/||A|| <= 2^-53 (T(A) = expm(A + E)): the largest theta with sum_k |c_k| theta^(k-1) <= 2^-53,
# where log(exp(-x) T(x)) = sum_k c_k x^k. Computed with exact rational power series; the same
# value is tabulated by Bader, Blanes & Casas, Mathematics 7(12):1174 (2019).
_THETA18 = 1.090863719290036
_DEGREE = 18
# Paterson-Stockmeyer form with blocks of four: T = B0 + A^4 (B1 + A^4 (B2 + A^4 (B3 + A^4 B4))),
# B_j = sum_i c[4j + i] A^i (i = 0..3), c[k] = 1/k! (k! is exact in a double for k <= 18, so each
# coefficient is correctly rounded); row j of _COEF holds block j's coefficients.
_COEF = np.array(
    [[1.0 / math.factorial(4 * j + i) if 4 * j + i <= _DEGREE else 0.0 for i in range(4)]
     for j in range(5)]
)


# Largest matrix the C code takes (MAXM in _expm.c); larger ones go through numpy.
_C_MAX_SIZE = 16
_NONFINITE = "matrix exponential of a matrix with NaN or inf entries"
_OVERFLOW = "matrix exponential of a matrix whose norm overflows"


def _load_c():
    spec = importlib.util.find_spec("cmpc.mpc._expm")
    if spec is None or spec.origin is None:
        return None
    lib = ctypes.CDLL(spec.origin)
    fn = lib.cmpc_expm_batched
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_long, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
    return fn


try:
    _c_expm = _load_c()
except (ImportError, OSError):  # pragma: no cover - a broken build: numpy does the work
    _c_expm = None


def _checked(M: np.ndarray) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.ndim != 3 or M.shape[1] != M.shape[2]:
        raise ValueError(f"expected a stack of square matrices (n, m, m), got shape {M.shape}")
    return M


def expm_batched(M: np.ndarray) -> np.ndarray:
    """``expm`` of each matrix of a stack.

    Parameters
    ----------
    M : ndarray, shape (n, m, m)

    Returns
    -------
    ndarray, shape (n, m, m)

    Raises
    ------
    ValueError
        If ``M`` is not a stack of square matrices, or holds NaN or inf.
    """
    M = _checked(M)
    n, m, _ = M.shape
    if _c_expm is None or not 0 < m <= _C_MAX_SIZE:
        return expm_batched_numpy(M)
    M = np.ascontiguousarray(M)
    E = np.empty_like(M)
    code = _c_expm(n, m, M.ctypes.data, E.ctypes.data)
    if code:
        raise ValueError(_NONFINITE if code == 1 else _OVERFLOW)
    return E


def expm_batched_numpy(M: np.ndarray) -> np.ndarray:
    """:func:`expm_batched` in numpy alone, vectorized over the stack (same algorithm)."""
    M = _checked(M)
    n, m, _ = M.shape
    # 1-norm of each matrix (largest absolute column sum); NaN or inf anywhere makes it non-finite.
    norm = np.einsum("nij->nj", np.abs(M)).max(axis=-1, initial=0.0)
    if not np.all(np.isfinite(norm)):
        raise ValueError(_NONFINITE if not np.all(np.isfinite(M)) else _OVERFLOW)
    if n == 0 or m == 0:
        return np.zeros_like(M)
    # Each matrix halved s times until its norm is <= theta, then squared s times back.
    s = np.ceil(np.log2(np.maximum(norm, _THETA18) / _THETA18)).astype(int)
    # The powers I, A, A^2, A^3 side by side, so that each block B_j is one matrix-vector
    # product of its four coefficients with them (numpy's elementwise scale-and-add on the stack
    # cost 2-3 times more).
    P = np.empty((4, n, m, m))
    P[0] = np.eye(m)
    np.multiply(M, np.exp2(-s)[:, None, None], out=P[1])  # scaled by a power of two: exact
    np.matmul(P[1], P[1], out=P[2])
    np.matmul(P[2], P[1], out=P[3])
    A4 = P[2] @ P[2]
    powers = P.reshape(4, n * m * m)
    R = (_COEF[4] @ powers).reshape(n, m, m)
    for j in (3, 2, 1, 0):
        R = A4 @ R
        R += (_COEF[j] @ powers).reshape(n, m, m)
    # Squaring back: all stages together while every one still needs it, then the stages that
    # were halved more often, sorted to the front so that each further squaring is a slice.
    s_min, s_max = int(s.min()), int(s.max())
    for _ in range(s_min):
        R = R @ R
    if s_max > s_min:
        order = np.argsort(-s, kind="stable")
        s_sorted = s[order]
        R = R[order]
        for k in range(s_min, s_max):
            c = int(np.count_nonzero(s_sorted > k))
            R[:c] = R[:c] @ R[:c]
        out = np.empty_like(R)
        out[order] = R
        R = out
    return R
