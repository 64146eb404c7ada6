"""Casadi helpers for building the OPF's NLP: an ordered builder of variables, parameters and constraints."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp


def sparse_dm(rows: np.ndarray, cols: np.ndarray, n_rows: int, n_cols: int) -> ca.DM:
    """A 0/1 casadi sparse matrix with ones at ``(rows[k], cols[k])`` (duplicates add up)."""
    mat = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_rows, n_cols))
    mat.sum_duplicates()
    sparsity = ca.Sparsity(n_rows, n_cols, mat.indptr.tolist(), mat.indices.tolist())
    return ca.DM(sparsity, mat.data.tolist())


class NlpBuilder:
    """Accumulates variables, parameters and constraint rows of the NLP in a fixed order."""

    def __init__(self, sym: type) -> None:
        self.sym = sym
        self._x: list[Any] = []
        self._p: list[Any] = []
        self._g: list[Any] = []
        self._n_x = 0
        self._n_p = 0
        self._n_g = 0
        self.lbx: list[np.ndarray] = []
        self.ubx: list[np.ndarray] = []
        self.x0: list[np.ndarray] = []
        self.lbg: list[np.ndarray] = []
        self.ubg: list[np.ndarray] = []

    def variable(self, name: str, lower: np.ndarray, upper: np.ndarray, init: np.ndarray) -> tuple[Any, slice]:
        size = len(lower)
        x = self.sym.sym(name, size)
        self._x.append(x)
        self.lbx.append(np.asarray(lower, dtype=float))
        self.ubx.append(np.asarray(upper, dtype=float))
        self.x0.append(np.asarray(init, dtype=float))
        where = slice(self._n_x, self._n_x + size)
        self._n_x += size
        return x, where

    def parameter(self, name: str, size: int) -> tuple[Any, slice]:
        p = self.sym.sym(name, size)
        self._p.append(p)
        where = slice(self._n_p, self._n_p + size)
        self._n_p += size
        return p, where

    def constraint(self, expr: Any, lower: np.ndarray, upper: np.ndarray) -> slice:
        size = expr.shape[0]
        self._g.append(expr)
        self.lbg.append(np.broadcast_to(np.asarray(lower, dtype=float), (size,)).copy())
        self.ubg.append(np.broadcast_to(np.asarray(upper, dtype=float), (size,)).copy())
        where = slice(self._n_g, self._n_g + size)
        self._n_g += size
        return where

    def nlp(self, objective: Any) -> dict[str, Any]:
        return {"x": ca.vertcat(*self._x), "p": ca.vertcat(*self._p), "f": objective, "g": ca.vertcat(*self._g)}
