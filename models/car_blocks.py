"""Products with a train's matrices car by car.

The cars of a train are not coupled to each other, so every matrix of the
sprung part and of its interface with the wheelsets (the vehicle unit's
C, K, Bu, Bv, Dx, Dv, Eu, Ev, its step's inverse and its rate map) is block
diagonal by car once its rows and columns are in car order, which
models.vehicle gives them.  A product block by block multiplies none of
the zeros between the cars; where the blocks themselves are mostly zeros
(the couplings with the wheelsets, 3-12 % full within a car) CSR is as
fast or faster, so ``car_product`` picks by the blocks' density
(`bench/bench_engines.py --part car-blocks`, docs/performance.md, "The
co-simulation's own work cut again").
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
    if not matrices or min(sizes.values()) == 0:
        return None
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


# the blocks' fill from which a product car by car pays over CSR
# (microseconds a product, quick train at 449 lanes / paper train at 201):
# the step's inverse (52 % full within a car) 15 / 30 against CSR's 35 / 48;
# C and K (27 %) 13 / 38 against 17 / 31; the couplings with the wheelsets
# (3-12 %) 14 / 32 against 7-11 / 10-18
DENSE_BLOCKS_FROM = 0.4


def car_product(a, row_ranges: list, col_ranges: list):
    """``a`` for products with the lanes: CarBlocks where its blocks are at
    least DENSE_BLOCKS_FROM full, else CSR."""
    blocks = CarBlocks(a, row_ranges, col_ranges)
    return blocks if blocks.fill >= DENSE_BLOCKS_FROM else sp.csr_matrix(np.asarray(a, float))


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
        size = sum(b.size for _, _, b in self.blocks)
        self.fill = np.count_nonzero(a) / size if size else 0.0  # within the blocks

    def __matmul__(self, x):
        x = np.asarray(x)
        make = np.empty if self._covered else np.zeros
        out = make((self.shape[0],) + x.shape[1:])
        for r, c, b in self.blocks:
            np.matmul(b, x[c], out=out[r])
        return out
