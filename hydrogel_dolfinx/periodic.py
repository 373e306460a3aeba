"""Periodic rectangular cell: minimum image and wrapping.

The cell is ``[0, Lx) x [0, Ly)`` described by ``box = np.array([Lx, Ly])``. For a separation
vector ``dr`` the minimum image is

    mi(dr) = dr - L * floor(dr / L + 1/2)      (per component),

which lies in ``[-L/2, L/2)``. Wrapping a position gives ``wrap(x) = x - L * floor(x / L)`` in
``[0, L)``. All functions broadcast over any leading shape ``(..., 2)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["minimum_image", "validate_box", "wrap"]


def validate_box(box: ArrayLike) -> NDArray[np.float64]:
    """Return ``box`` as a float64 array of shape (2,), raising ValueError unless it holds two
    positive finite numbers."""
    try:
        arr = np.asarray(box, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"box must be two positive finite numbers, got {box!r}") from exc
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ValueError(f"box must be two positive finite numbers [Lx, Ly], got {box!r}")
    return arr


def minimum_image(dr: ArrayLike, box: ArrayLike) -> NDArray[np.float64]:
    """Minimum image of separation vectors: ``dr - L floor(dr/L + 1/2)``, in ``[-L/2, L/2)``."""
    dr = np.asarray(dr, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    out = dr - box * np.floor(dr / box + 0.5)
    # Rounding can land exactly on +L/2; fold it to -L/2 to keep the half-open interval.
    return np.where(out >= 0.5 * box, out - box, out)


def wrap(x: ArrayLike, box: ArrayLike) -> NDArray[np.float64]:
    """Positions folded into the cell: ``x - L floor(x/L)``, in ``[0, L)``."""
    x = np.asarray(x, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    out = x - box * np.floor(x / box)
    # A tiny negative x gives exactly L after rounding; cKDTree(boxsize=L) rejects that.
    return np.where(out >= box, out - box, out)
