"""Sparse assembly by COO triplets (one entry point, as in scikit-fem)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class Assembler:
    """Accumulates element contributions to M, C and K.

    DOF index -1 marks a fixed (grounded) DOF; its rows and columns are
    dropped, which is how supports to rigid ground are imposed.
    """

    def __init__(self, n_dof: int):
        self.n = n_dof
        self._t = {"M": [], "C": [], "K": []}

    def add(self, which: str, dofs, mat) -> None:
        dofs = np.asarray(dofs)
        mat = np.asarray(mat, dtype=float)
        keep = dofs >= 0
        if keep.all():
            d, m = dofs, mat
        elif keep.any():
            d, m = dofs[keep], mat[np.ix_(keep, keep)]
        else:
            return
        # the (row, column) of every entry, row-major as m.flatten() (a copy)
        self._t[which].append((np.repeat(d, len(d)), np.tile(d, len(d)), m.flatten()))

    def add_spring(self, dofs, row, k: float, c: float = 0.0) -> None:
        """Spring (and damper) on the relative displacement ``row . u[dofs]``."""
        row = np.asarray(row, dtype=float)
        outer = np.outer(row, row)
        if k:
            self.add("K", dofs, k * outer)
        if c:
            self.add("C", dofs, c * outer)

    def matrix(self, which: str) -> sp.csr_matrix:
        parts = self._t[which]
        if not parts:
            return sp.csr_matrix((self.n, self.n))
        r = np.concatenate([p[0] for p in parts])
        c = np.concatenate([p[1] for p in parts])
        v = np.concatenate([p[2] for p in parts])
        return sp.csr_matrix((v, (r, c)), shape=(self.n, self.n))
