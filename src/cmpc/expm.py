"""Batched matrix exponential for many small matrices at once.

``scipy.linalg.expm`` accepts a stack but loops over it in Python (about 25 us a matrix); the
control loop needs 50-200 exponentials of 7 x 7 matrices every 20 ms. This is the
scaling-and-squaring method with the degree-13 Pade approximant (Higham, SIAM J. Matrix Anal.
Appl. 26(4), 2005), vectorized over the stack with one common scaling.
"""

from __future__ import annotations

import numpy as np

__all__ = ["expm_batched"]

# Pade(13) coefficients and the 1-norm bound below which it is accurate to double precision
# (Higham 2005, Table 2.3: theta_13 = 5.371920351148152).
_B = (
    64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
    129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
    40840800.0, 960960.0, 16380.0, 182.0, 1.0,
)
_THETA13 = 5.371920351148152


def expm_batched(M: np.ndarray) -> np.ndarray:
    """``expm`` of each matrix of a stack.

    Parameters
    ----------
    M : ndarray, shape (n, m, m)

    Returns
    -------
    ndarray, shape (n, m, m)
    """
    M = np.asarray(M, dtype=float)
    if M.ndim != 3 or M.shape[1] != M.shape[2]:
        raise ValueError(f"expected a stack of square matrices (n, m, m), got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError("matrix exponential of a matrix with NaN or inf entries")
    norm = np.max(np.sum(np.abs(M), axis=1), axis=-1) if M.size else np.zeros(0)
    top = float(np.max(norm)) if norm.size else 0.0
    s = max(0, int(np.ceil(np.log2(top / _THETA13)))) if top > _THETA13 else 0
    A = M / (2.0**s)
    eye = np.broadcast_to(np.eye(M.shape[1]), M.shape)
    b = _B
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    R = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        R = R @ R
    return R
