r"""Periodic Delaunay triangulation of particle centroids and its piecewise-affine strain.

Triangulation. The centroids ``c (N, 2)``, wrapped into the cell, are replicated over the
3 x 3 images ``c + (i Lx, j Ly)``, ``i, j in {-1, 0, 1}``, and triangulated
(:class:`scipy.spatial.Delaunay`). Each periodic triangle appears there once per image; the copy
kept is the one whose vertex of smallest point index lies in the central image. Its vertices
are ``X_v = wrap(c)[tri_v] + img_v * box``. On the torus ``V - E + F = 0`` and ``3F = 2E``, so
points in general position give exactly ``F = 2N`` triangles tiling an area ``Lx Ly``.

Strain. With increments ``dU_v`` at the vertices (``dc`` plus ``s * dbox`` for a vertex copy
shifted by ``s * box`` from the particle's stored centroid), the triangle's displacement
gradient ``G`` solves ``dU_i - dU_0 = G (X_i - X_0)``, ``i = 1, 2``. Its axial shear is
``(G_xx - G_yy) / 2``, reported divided by the imposed ``eps``. Because the interpolated
field minus ``diag(dbox / box) X`` is periodic, the area-weighted mean of ``G`` over the
triangulation is exactly ``diag(dbox / box)`` whatever ``dc``: information on non-affine
motion is in the plain mean and the spread, not the area-weighted mean.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import Delaunay

from hydrogel_dolfinx.periodic import validate_box, wrap

__all__ = ["delaunay_strain", "periodic_delaunay"]

_IMAGES = np.array([(0, 0)] + [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if i or j])


def _signed_areas(
    cw: NDArray[np.float64], tri: NDArray[np.int64], img: NDArray[np.int64], box: NDArray
) -> NDArray[np.float64]:
    X = cw[tri] + img * box
    e1, e2 = X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def _triangulate(
    cw: NDArray[np.float64], box: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    n = cw.shape[0]
    pts = (cw[None, :, :] + _IMAGES[:, None, :] * box).reshape(-1, 2)
    simp = Delaunay(pts).simplices.astype(np.int64)
    tri = simp % n
    img = _IMAGES[simp // n]
    rep = np.argmin(tri, axis=1)
    keep = np.all(img[np.arange(tri.shape[0]), rep] == 0, axis=1)
    return tri[keep], img[keep]


def periodic_delaunay(
    c: ArrayLike, box: ArrayLike
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Triangles ``(T, 3)`` (point indices, ccw) and image shifts ``(T, 3, 2)`` (int, relative to
    ``wrap(c, box)``) of the periodic Delaunay triangulation; ``T = 2N``.

    Cocircular points (a perfect square lattice) make the split of a cell arbitrary, and the
    9 copies may be split differently. If the check ``T = 2N``, area ``= Lx Ly`` fails, the
    triangulation is redone on points moved by ``1e-8`` of the mean spacing, the same for all
    copies, which picks one valid Delaunay split consistently; areas etc. use the true points.
    """
    box = validate_box(box)
    cw = wrap(np.asarray(c, dtype=np.float64).reshape(-1, 2), box)
    n = cw.shape[0]
    if n < 3:
        raise ValueError(f"need at least 3 points, got {n}")
    spacing = np.sqrt(box.prod() / n)
    rng = np.random.default_rng(0)
    for jitter in (0.0, 1e-8 * spacing):
        cj = wrap(cw + jitter * rng.standard_normal(cw.shape), box)
        tri, img = _triangulate(cj, box)
        # shifts valid for the unjittered points even if a jittered one crossed the cell edge
        img = img + np.rint((cj - cw) / box).astype(np.int64)[tri]
        area = _signed_areas(cw, tri, img, box)
        if tri.shape[0] == 2 * n and abs(np.abs(area).sum() - box.prod()) < 1e-9 * box.prod():
            break
    else:
        raise RuntimeError(
            f"periodic Delaunay gave {tri.shape[0]} triangles for {n} points (expected {2 * n}); "
            "the points may be too few or too clustered for a 3x3 replication"
        )
    # ccw orientation so areas and gradients come out with a fixed sign convention
    flip = area < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    img[flip] = img[flip][:, [0, 2, 1]]
    return tri, img


def delaunay_strain(
    c: ArrayLike,
    dc: ArrayLike,
    box: ArrayLike,
    eps: float,
    triangles: ArrayLike,
    images: ArrayLike,
    dbox: ArrayLike | None = None,
) -> dict[str, NDArray | float]:
    r"""Per-triangle displacement gradient of centroid increments ``dc`` (see module docstring).

    ``c`` must be the centroids given to :func:`periodic_delaunay` and ``dc`` their increments
    in the same (stored, possibly unwrapped) frame. ``dbox`` is the cell increment; ``None``
    means the pure-shear step ``eps * (Lx, -Ly)`` that goes with ``E = eps diag(1, -1)``.

    Returns ``G (T, 2, 2)``, ``strain = (G_xx - G_yy) / (2 eps)``, ``area``, and the plain and
    area-weighted ``mean`` / ``mean_area`` and standard deviations ``std`` / ``std_area`` of
    ``strain``.
    """
    box = validate_box(box)
    c = np.asarray(c, dtype=np.float64).reshape(-1, 2)
    dc = np.asarray(dc, dtype=np.float64).reshape(-1, 2)
    tri = np.asarray(triangles, dtype=np.int64)
    img = np.asarray(images, dtype=np.int64)
    dbox = eps * box * np.array([1.0, -1.0]) if dbox is None else np.asarray(dbox, float)
    cw = wrap(c, box)
    # shifts of each vertex copy relative to the stored centroid, not the wrapped one
    total = img + np.rint((cw - c) / box).astype(np.int64)[tri]
    X = cw[tri] + img * box
    dU = dc[tri] + total * dbox
    Xm = np.stack([X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]], axis=-1)  # columns X_i - X_0
    Um = np.stack([dU[:, 1] - dU[:, 0], dU[:, 2] - dU[:, 0]], axis=-1)
    G = Um @ np.linalg.inv(Xm)
    area = 0.5 * np.abs(np.linalg.det(Xm))
    strain = (G[:, 0, 0] - G[:, 1, 1]) / (2.0 * eps)
    mean_area = float(area @ strain / area.sum())
    return {
        "G": G,
        "strain": strain,
        "area": area,
        "mean": float(strain.mean()),
        "mean_area": mean_area,
        "std": float(strain.std()),
        "std_area": float(np.sqrt(area @ (strain - mean_area) ** 2 / area.sum())),
    }
