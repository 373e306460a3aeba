"""Verlet-style neighbour list of point pairs in a periodic rectangular cell.

The list holds every pair ``(i, j)``, ``i < j``, of points belonging to different particles
(``owner[i] != owner[j]``) whose minimum-image distance at allocation time is below
``cutoff + skin``. If no point has moved by more than ``skin / 2`` since then, any pair now
closer than ``cutoff`` was closer than ``cutoff + skin`` at allocation (each distance changed by
at most ``skin``), so the stale list is still complete for the cut-off ``cutoff``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from hydrogel_dolfinx.periodic import minimum_image, validate_box, wrap

__all__ = ["NeighborList", "allocate", "needs_rebuild", "update"]


@dataclass
class NeighborList:
    """Candidate pairs ``(M, 2)`` int64 with ``i < j``, built at ``reference`` positions ``(n, 2)``
    in cell ``box`` for interaction range ``cutoff`` plus ``skin``."""

    pairs: NDArray[np.int64]
    reference: NDArray[np.float64]
    box: NDArray[np.float64]
    cutoff: float
    skin: float

    @property
    def n_pairs(self) -> int:
        return int(self.pairs.shape[0])


def _as_points(x: ArrayLike) -> NDArray[np.float64]:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"x must have shape (n, 2), got {x.shape}")
    return x


def allocate(
    x: ArrayLike, owner: ArrayLike, box: ArrayLike, cutoff: float, skin: float
) -> NeighborList:
    """Pairs ``i < j`` with ``owner[i] != owner[j]`` and ``|mi(x_i - x_j)| < cutoff + skin``.

    Requires ``cutoff > 0``, ``skin >= 0`` and ``cutoff + skin < min(box) / 2`` so that the
    minimum image is the only image within range.
    """
    x = _as_points(x)
    box = validate_box(box)
    owner = np.asarray(owner).reshape(-1)
    if owner.shape[0] != x.shape[0]:
        raise ValueError(f"owner must have length {x.shape[0]}, got {owner.shape[0]}")
    cutoff = float(cutoff)
    skin = float(skin)
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ValueError(f"cutoff must be > 0, got {cutoff}")
    if not (np.isfinite(skin) and skin >= 0):
        raise ValueError(f"skin must be >= 0, got {skin}")
    rlist = cutoff + skin
    if rlist >= 0.5 * box.min():
        raise ValueError(
            f"cutoff + skin = {rlist} must be < min(box)/2 = {0.5 * box.min()} "
            "(minimum image would be ambiguous)"
        )

    tree = cKDTree(wrap(x, box), boxsize=box)
    # Query slightly wide, then filter with our own minimum image so the result matches
    # the strict '<' definition exactly, independent of the tree's rounding.
    pairs = tree.query_pairs(rlist * (1.0 + 1e-12), output_type="ndarray").astype(np.int64)
    pairs = pairs.reshape(-1, 2)
    if pairs.shape[0]:
        i, j = pairs[:, 0], pairs[:, 1]
        d = minimum_image(x[i] - x[j], box)
        keep = (owner[i] != owner[j]) & (np.einsum("ij,ij->i", d, d) < rlist * rlist)
        pairs = pairs[keep]
        # Deterministic order (tree traversal order is an implementation detail).
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    return NeighborList(
        pairs=np.ascontiguousarray(pairs, dtype=np.int64),
        reference=x.copy(),
        box=box.copy(),
        cutoff=cutoff,
        skin=skin,
    )


def needs_rebuild(nl: NeighborList, x: ArrayLike, box: ArrayLike) -> bool:
    """True if the box changed, the point count changed, or ``max_p |mi(x_p - ref_p)| > skin/2``."""
    x = _as_points(x)
    box = validate_box(box)
    if not np.array_equal(box, nl.box) or x.shape != nl.reference.shape:
        return True
    if x.shape[0] == 0:
        return False
    d = minimum_image(x - nl.reference, box)
    return bool(np.einsum("ij,ij->i", d, d).max() > 0.25 * nl.skin * nl.skin)


def update(nl: NeighborList, x: ArrayLike, owner: ArrayLike, box: ArrayLike) -> NeighborList:
    """Return ``nl`` itself if still valid, else a fresh list with the same cutoff and skin."""
    if not needs_rebuild(nl, x, box):
        return nl
    return allocate(x, owner, box, nl.cutoff, nl.skin)
