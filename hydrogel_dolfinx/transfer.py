"""State transfer between two meshes of the same packing (pure numpy/scipy on the dofs).

Every particle keeps its identity and dry shape on both meshes; only the node sets differ.
:func:`carry` gives the target mesh's nodes the displacement the source mesh's material has
there: piecewise-linear interpolation over the particle's dry nodes (the dry disk is
triangulated by Delaunay; inside the source's dry polygon the interpolant is exact for affine
fields). A target node just outside the source's polygon (between its chords and the circle)
takes the value at its projection on the nearest polygon edge — linear along the edge, so a
stretched surface layer is not flattened as a nearest-node value would.

The result is a starting point: the target mesh then finds its own equilibrium.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay

__all__ = ["carry", "interpolate_extend"]


def interpolate_extend(X: np.ndarray, values: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolant of ``values`` (n, m) at the nodes ``X`` (n, 2) evaluated
    at ``points`` (p, 2); outside the convex hull, the value at the projection on the
    nearest hull edge."""
    tri = Delaunay(X)
    simplex = tri.find_simplex(points)
    inside = simplex >= 0
    out = np.empty((len(points), values.shape[1]))
    T = tri.transform[simplex[inside]]
    b = np.einsum("pij,pj->pi", T[:, :2, :], points[inside] - T[:, 2, :])
    bary = np.column_stack([b, 1.0 - b.sum(axis=1)])
    out[inside] = np.einsum("pi,pij->pj", bary, values[tri.simplices[simplex[inside]]])
    if not inside.all():
        a, e = X[tri.convex_hull[:, 0]], X[tri.convex_hull[:, 1]]
        p = points[~inside][:, None, :]
        t = np.clip(np.einsum("pej,ej->pe", p - a, e - a) / np.sum((e - a) ** 2, axis=1),
                    0.0, 1.0)
        gap = np.linalg.norm(a + t[..., None] * (e - a) - p, axis=2)
        edge = np.argmin(gap, axis=1)
        w = t[np.arange(len(edge)), edge][:, None]
        out[~inside] = ((1 - w) * values[tri.convex_hull[edge, 0]]
                        + w * values[tri.convex_hull[edge, 1]])
    return out


def carry(source, target) -> np.ndarray:
    """Displacement (``target.u.x.array`` layout) that puts ``target``'s nodes where
    ``source``'s material is; both are serial :class:`~hydrogel_dolfinx.model.PackingModel`
    of packings with the same particles (centres may differ by a translation per particle)."""
    Xs, us = source.X, source.positions() - source.X
    Xt = target.X
    u = np.empty_like(Xt)
    for k in range(source.packing.n_particles):
        s, t = source.particle_of_dof == k, target.particle_of_dof == k
        shift = source.packing.centers[k] - target.packing.centers[k]
        u[t] = interpolate_extend(Xs[s], us[s], Xt[t] + shift) + shift
    return u.ravel()
