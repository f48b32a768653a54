"""Bipartite approximation of the graph edit distance between point sets (Riesen & Bunke 2009).

A point set is a graph whose nodes are the points. Editing set U (n points) into set V
(m points) substitutes, deletes and inserts nodes; Riesen & Bunke's square (n + m) x (n + m)
cost matrix holds

    [ C (n x m)  substitutions   | D (n x n) deletions: tau on the diagonal, inf elsewhere ]
    [ I (m x m)  insertions: tau | 0 (m x n)                                               ]
     on the diagonal, inf elsewhere

with c_ij = ||u_i - v_j|| (map units) and tau the constant cost of deleting or inserting one
point. The optimal assignment of that matrix (Hungarian method; here
scipy.optimize.linear_sum_assignment) gives the edit path, and its cost is the distance. The
node-only costs make it an upper bound of the exact edit distance of the edgeless graphs and,
here, equal to it; edges are not used since ICP has already aligned the sets' geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

_FORBIDDEN = 1e12  # stands for infinity: finite so the solver never sees an infeasible matrix


@dataclass(frozen=True)
class BpResult:
    """An approximate edit path between U (n points) and V (m points).

    distance: float, the assignment cost. substitutions: (k, 2) int64 pairs (i in U, j in V).
    deleted: (n - k,) int64 indices of U. inserted: (m - k,) int64 indices of V.
    """

    distance: float
    substitutions: np.ndarray
    deleted: np.ndarray
    inserted: np.ndarray


def cost_matrix(u: np.ndarray, v: np.ndarray, tau: float) -> np.ndarray:
    """((n + m), (n + m)) float64 Riesen & Bunke cost matrix of point sets u (n, 3), v (m, 3)."""
    n, m = len(u), len(v)
    c = np.zeros((n + m, n + m), dtype=np.float64)
    if n and m:
        c[:n, :m] = cdist(u, v)
    c[:n, m:] = _FORBIDDEN
    c[n:, :m] = _FORBIDDEN
    c[np.arange(n), m + np.arange(n)] = tau
    c[n + np.arange(m), np.arange(m)] = tau
    return c


def bp_distance(u: np.ndarray, v: np.ndarray, tau: float = 1.0) -> BpResult:
    """Bipartite graph edit distance between point sets u (n, 3) and v (m, 3), float64.

    tau: deletion / insertion cost of one point (> 0). A substitution dearer than a deletion
    plus an insertion (2 tau) is never chosen, so tau also caps how far a pair may lie.
    """
    if not tau > 0:
        raise ValueError(f"tau (the deletion/insertion cost) must be > 0, got {tau}")
    uu = np.asarray(u, dtype=np.float64).reshape(-1, 3)
    vv = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    n, m = len(uu), len(vv)
    if n + m == 0:
        empty = np.zeros(0, dtype=np.int64)
        return BpResult(0.0, np.zeros((0, 2), dtype=np.int64), empty, empty)
    c = cost_matrix(uu, vv, tau)
    rows, cols = linear_sum_assignment(c)
    total = float(c[rows, cols].sum())
    sub = (rows < n) & (cols < m)
    deleted = rows[(rows < n) & (cols >= m)]
    inserted = cols[(rows >= n) & (cols < m)]
    pairs = np.stack([rows[sub], cols[sub]], axis=1).astype(np.int64)
    return BpResult(total, pairs, deleted.astype(np.int64), inserted.astype(np.int64))
