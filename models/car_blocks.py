"""Products with a train's matrices car by car.

The cars of a train are not coupled to each other, so every matrix of the
sprung part and of its interface with the wheelsets (the vehicle unit's
C, K, Bu, Bv, Dx, Dv, Eu, Ev, its step's inverse and its rate map) is block
diagonal by car once its rows and columns are in car order, which
models.vehicle gives them.  A product block by block multiplies none of
the zeros between the cars: with 201-449 lanes, 3-4 times faster than CSR
on a paper train (8 cars, 1/8 full) and 1.3-1.5 times faster than a dense
product on the quick case's two cars (docs/performance.md, "The vehicle's
products car by car").
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def car_ranges(sizes: dict, matrices: list) -> dict | None:
    """The rows of each kind of vector (``sizes``: kind -> length, e.g. the
    sprung states "x" and the wheelset motion "q") that belong to each car:
    kind -> [slice per car], the cars in order.  ``matrices``: (row kind,
    column kind, matrix) of every matrix that couples them.  A car is the
    smallest set of connected rows that spans runs: a car's vertical and
    lateral motions are not coupled, but their rows interleave.  None
    unless every car holds a run of every kind, the cars in the same order
    in each."""
    kinds = list(sizes)
    start = dict(zip(kinds, np.cumsum([0] + [sizes[k] for k in kinds])[:-1].tolist()))
    n = sum(sizes.values())
    rows, cols = [], []
    for rk, ck, a in matrices:
        r, c = np.nonzero(np.asarray(a))
        rows.append(r + start[rk]), cols.append(c + start[ck])
    graph = sp.coo_matrix((np.ones(sum(len(r) for r in rows)),
                           (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    n_sets, label = connected_components(graph, directed=False)
    car = _merge_interleaved(n_sets, [label[start[k]:start[k] + sizes[k]] for k in kinds])
    out, orders = {}, []
    for k in kinds:
        lab = car[label[start[k]:start[k] + sizes[k]]]
        bounds = np.concatenate([[0], np.flatnonzero(np.diff(lab)) + 1, [sizes[k]]])
        order = lab[bounds[:-1]]
        if len(set(order.tolist())) != len(order):  # a car in two runs
            return None
        orders.append(order)
        out[k] = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
    if any(not np.array_equal(o, orders[0]) for o in orders):
        return None
    return out


def _merge_interleaved(n_sets: int, labels: list) -> np.ndarray:
    """Per connected set, the car it belongs to: sets whose rows' spans
    overlap in any kind (``labels``: the set of every row, per kind) are one
    car."""
    parent = list(range(n_sets))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for lab in labels:
        if len(lab) == 0:
            continue
        idx = np.arange(len(lab))
        sets = np.unique(lab)
        lo = np.array([idx[lab == s].min() for s in sets])
        hi = np.array([idx[lab == s].max() for s in sets])
        order = np.argsort(lo)
        reach, owner = -1, None
        for i in order:  # a sweep over the spans in order of their start
            if lo[i] <= reach:
                parent[root(int(sets[i]))] = root(owner)
            if hi[i] > reach:
                reach, owner = hi[i], int(sets[i])
    return np.array([root(i) for i in range(n_sets)])


class CarBlocks:
    """A matrix applied block by block: rows ``row_ranges[c]`` take columns
    ``col_ranges[c]`` (one pair per car); its entries outside the blocks
    must be zero (checked).  ``blocks @ x`` for x of shape (columns, lanes)
    or (columns,)."""

    def __init__(self, a, row_ranges: list, col_ranges: list):
        a = np.asarray(a, float)
        self.shape = a.shape
        self.blocks = [(r, c, np.ascontiguousarray(a[r, c]))
                       for r, c in zip(row_ranges, col_ranges)]
        rebuilt = np.zeros_like(a)
        for r, c, b in self.blocks:
            rebuilt[r, c] = b
        if not np.array_equal(rebuilt, a):
            raise ValueError("a matrix with entries coupling two cars")
        self._covered = sum(r.stop - r.start for r, _, _ in self.blocks) == a.shape[0]

    def __matmul__(self, x):
        x = np.asarray(x)
        make = np.empty if self._covered else np.zeros
        out = make((self.shape[0],) + x.shape[1:])
        for r, c, b in self.blocks:
            np.matmul(b, x[c], out=out[r])
        return out
