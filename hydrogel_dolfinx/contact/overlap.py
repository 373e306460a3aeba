"""Interpenetration of particles: is a surface node inside another particle?

The node-pair repulsion is a wall only where nodes are dense. Under a large compressive load a
surface can open between two of its nodes and let a corner of its neighbour through, and past
the wall the contact energy vanishes: an energy descent then walks into overlapping particles.
Such states are outside the model (particles do not overlap), so the solver treats them like
``J ≤ 1``, as a domain error.

Each particle's boundary is a closed polygon through its surface nodes (the rings of
:func:`~hydrogel_dolfinx.contact.surface.surface_rings`). A node ``i`` is tested against the
polygon of another particle ``l`` only if it is in a neighbour-list pair with a node ``j`` of
``l``: a node crossing into ``l`` passes within a surface spacing of one of ``l``'s nodes.
The test point is the image of ``x_i`` nearest to ``x_j`` (minimum image), and ``l``'s
polygon is unwrapped (its nodes are contiguous in space), so the test works across the
periodic boundary.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hydrogel_dolfinx.periodic import minimum_image

__all__ = ["penetrating_nodes", "points_in_polygon"]


def points_in_polygon(p: ArrayLike, poly: ArrayLike) -> NDArray[np.bool_]:
    """Even–odd (crossing number) test of points ``p (m, 2)`` against a closed polygon."""
    p = np.asarray(p, dtype=float).reshape(-1, 2)
    a = np.asarray(poly, dtype=float)
    b = np.roll(a, -1, axis=0)
    py = p[:, 1:2]
    straddle = (a[None, :, 1] > py) != (b[None, :, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (py - a[None, :, 1]) / (b[None, :, 1] - a[None, :, 1])
    x_cross = a[None, :, 0] + t * (b[None, :, 0] - a[None, :, 0])
    crossings = np.count_nonzero(straddle & (p[:, 0:1] < x_cross), axis=1)
    return crossings % 2 == 1


def penetrating_nodes(
    x: ArrayLike,
    owner: ArrayLike,
    rings: list[NDArray[np.int64]],
    pairs: ArrayLike,
    box: ArrayLike,
    within: float = np.inf,
    tested: tuple[int, int] | None = None,
) -> NDArray[np.int64]:
    """Indices of nodes lying inside a particle other than their own (sorted, unique).

    Only pairs closer than ``within`` are candidates: a node that has just crossed a surface
    is within a surface spacing of one of its nodes, far inside the contact cut-off.
    ``tested = (lo, hi)`` tests only the nodes ``lo ≤ i < hi`` (each node's test is its own,
    so ranks can share the nodes out)."""
    x = np.asarray(x, dtype=float)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if pairs.size == 0:
        return np.zeros(0, dtype=np.int64)
    owner = np.asarray(owner)
    # each pair tests both ways: node (column 0) against the particle of node (column 1)
    node = np.concatenate([pairs[:, 0], pairs[:, 1]])
    near = np.concatenate([pairs[:, 1], pairs[:, 0]])
    if tested is not None:
        mine = (node >= tested[0]) & (node < tested[1])
        node, near = node[mine], near[mine]
    d = minimum_image(x[node] - x[near], box)
    close = np.einsum("ij,ij->i", d, d) < within * within
    node, near, d = node[close], near[close], d[close]
    # one test per (node, particle): any partner of that particle gives the same image of
    # x_i (a particle spans less than half the cell)
    key = node * (len(rings) + 1) + owner[near]
    _, pick = np.unique(key, return_index=True)
    node, near, d = node[pick], near[pick], d[pick]
    target = owner[near]
    order = np.argsort(target, kind="stable")
    bounds = np.searchsorted(target[order], np.arange(len(rings) + 1))
    inside = np.zeros(node.size, dtype=bool)
    for k in range(len(rings)):
        sel = order[bounds[k]:bounds[k + 1]]
        if sel.size:
            inside[sel] = points_in_polygon(x[near[sel]] + d[sel], x[rings[k]])
    return np.unique(node[inside])
