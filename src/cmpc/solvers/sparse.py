"""Sparse matrices with a fixed pattern whose numbers change from step to step.

The QP's sparsity pattern is fixed by the horizon and the number of trajectories; only the
numbers change in the control loop. :class:`FixedPattern` computes, once, where each COO entry
lands in the CSC data array, so an update is one fancy-indexing assignment instead of a new
scipy matrix built element by element.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["FixedPattern"]


class FixedPattern:
    """A CSC matrix of a fixed pattern, filled from values given in COO entry order.

    Parameters
    ----------
    rows, cols : ndarray of int, shape (nnz,)
        Entry coordinates; each (row, col) pair must appear once.
    shape : tuple of int
        Matrix shape.
    """

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]):
        rows = np.asarray(rows, dtype=np.int64)
        cols = np.asarray(cols, dtype=np.int64)
        if rows.shape != cols.shape or rows.ndim != 1:
            raise ValueError(f"rows and cols must be 1-D of one length, got {rows.shape}, {cols.shape}")
        nnz = rows.size
        if nnz and (rows.min() < 0 or cols.min() < 0 or rows.max() >= shape[0] or cols.max() >= shape[1]):
            raise ValueError(f"entries out of bounds for shape {shape}")
        key = rows * shape[1] + cols
        if np.unique(key).size != nnz:
            raise ValueError("duplicate (row, col) entries in a fixed pattern")
        # Tag entries with 1..nnz so the CSC conversion reveals where each one goes.
        tags = sp.csc_matrix(
            (np.arange(1, nnz + 1, dtype=float), (rows, cols)), shape=shape
        )
        tags.sort_indices()
        self._order = tags.data.astype(np.int64) - 1
        self.matrix = sp.csc_matrix((np.zeros(nnz), tags.indices.copy(), tags.indptr.copy()), shape=shape)
        self.rows = rows
        self.cols = cols
        self.shape = shape

    @property
    def nnz(self) -> int:
        """Number of entries of the pattern (explicit zeros included)."""
        return int(self.rows.size)

    def fill(self, values: np.ndarray) -> sp.csc_matrix:
        """Write ``values`` (COO entry order) into the matrix in place and return it.

        Parameters
        ----------
        values : ndarray, shape (nnz,)

        Returns
        -------
        scipy.sparse.csc_matrix
            The pattern's own matrix (the same object every call).
        """
        values = np.asarray(values, dtype=float)
        if values.shape != (self.nnz,):
            raise ValueError(f"expected {self.nnz} values, got shape {values.shape}")
        self.matrix.data[:] = values[self._order]
        return self.matrix
