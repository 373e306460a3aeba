r"""Node-pair contact law between boundary points of different particles (pure numpy).

Pair potential (soft inverse power law) with strength ``V0``, length ``R`` and exponent ``a``:

    V(r)   = V0 (r/R)^(-a),
    V'(r)  = -a V(r) / r,
    V''(r) = a (a + 1) V(r) / r^2.

It is cut off at ``rc`` in shifted-force form so that energy and force are continuous there:

    phi(r) = V(r) - V(rc) - V'(rc) (r - rc)   for r < rc,   phi(r) = 0   for r >= rc,
    phi'(r) = V'(r) - V'(rc),   phi''(r) = V''(r)           (r < rc; all zero beyond).

(``phi''`` jumps from ``V''(rc)`` to 0 at ``rc``.) This is deliberate: a contact that barely
touches keeps a finite stiffness, so Newton's method on the piecewise-smooth energy stays
superlinear (semismooth) instead of slowing down on the degenerate, cubic energy of a
cut-off that is also C² — the situation of every contact near jamming and of rattlers.

For a list of pairs ``(i, j)`` with
``d = mi(x_i - x_j)`` (minimum image in the periodic cell), ``r = |d|`` and ``n = d / r``:

    E = sum_pairs phi(r),
    dE/dx_i = +phi'(r) n,   dE/dx_j = -phi'(r) n,
    K = phi''(r) n n^T + (phi'(r) / r) (I - n n^T),

and the Hessian receives ``+K`` in blocks ``(i, i)``, ``(j, j)`` and ``-K`` in ``(i, j)``,
``(j, i)``.

``V0`` has units of energy (in the package's scaling, ``N k T`` times a length squared, i.e.
energy per unit thickness of the 2D particles); ``R`` and ``rc`` are lengths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from hydrogel_dolfinx.periodic import minimum_image

__all__ = [
    "ContactLaw",
    "energy",
    "gradient",
    "hessian_blocks",
    "hessian_coo",
    "hessian_csr",
    "pair_distances",
    "pair_potential",
]


@dataclass(frozen=True)
class ContactLaw:
    """Shifted-force inverse-power contact law ``V(r) = V0 (r/R)^(-a)`` cut off at ``rc``.

    ``rc=None`` means ``rc = 1.5 R``; the resolved value is stored.
    """

    V0: float
    R: float
    a: float = 12.0
    rc: float | None = None

    def __post_init__(self) -> None:
        labels = {"V0": "contact strength V0", "R": "contact length R", "a": "contact exponent a"}
        for name, label in labels.items():
            raw = getattr(self, name)
            try:
                value = float(raw)
            except (TypeError, ValueError):
                value = math.nan
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{label} must be > 0, got {raw}")
            object.__setattr__(self, name, value)
        try:
            rc = 1.5 * self.R if self.rc is None else float(self.rc)
        except (TypeError, ValueError):
            rc = math.nan
        if not (math.isfinite(rc) and rc > 0):
            raise ValueError(f"contact cutoff rc must be > 0, got {self.rc}")
        object.__setattr__(self, "rc", rc)

    def V(self, r: ArrayLike) -> NDArray[np.float64]:
        """Uncut potential ``V0 (r/R)^(-a)``."""
        return self.V0 * (np.asarray(r, dtype=np.float64) / self.R) ** (-self.a)


def pair_potential(
    law: ContactLaw, r: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Return ``(phi, phi', phi'')`` at distances ``r`` (any shape); zero for ``r >= rc``."""
    r = np.asarray(r, dtype=np.float64)
    inside = r < law.rc
    # Evaluate only where needed; a dummy rc elsewhere avoids overflow at r = 0 / huge r.
    rs = np.where(inside, r, law.rc)
    a, rc = law.a, law.rc
    v = law.V(rs)
    vc = law.V0 * (rc / law.R) ** (-a)
    dvc = -a * vc / rc
    phi = np.where(inside, v - vc - dvc * (rs - rc), 0.0)
    dphi = np.where(inside, -a * v / rs - dvc, 0.0)
    d2phi = np.where(inside, a * (a + 1.0) * v / (rs * rs), 0.0)
    return phi, dphi, d2phi


def _pairs(pairs: ArrayLike) -> NDArray[np.int64]:
    p = np.asarray(pairs, dtype=np.int64)
    if p.size == 0:
        return np.empty((0, 2), dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"pairs must have shape (M, 2), got {p.shape}")
    return p


def _separations(
    x: ArrayLike, pairs: ArrayLike, box: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Minimum-image ``d = mi(x_i - x_j)`` (M, 2), ``r = |d|`` (M,) and the pair array."""
    x = np.asarray(x, dtype=np.float64)
    p = _pairs(pairs)
    d = minimum_image(x[p[:, 0]] - x[p[:, 1]], box)
    return d, np.sqrt(np.einsum("ij,ij->i", d, d)), p


def pair_distances(x: ArrayLike, pairs: ArrayLike, box: ArrayLike) -> NDArray[np.float64]:
    """Minimum-image distances ``r = |mi(x_i - x_j)|`` for each pair, shape (M,)."""
    return _separations(x, pairs, box)[1]


def energy(law: ContactLaw, x: ArrayLike, pairs: ArrayLike, box: ArrayLike) -> float:
    """Total contact energy ``E = sum_pairs phi(|mi(x_i - x_j)|)``."""
    _, r, _ = _separations(x, pairs, box)
    return float(pair_potential(law, r)[0].sum())


def gradient(
    law: ContactLaw, x: ArrayLike, pairs: ArrayLike, box: ArrayLike
) -> NDArray[np.float64]:
    """``dE/dx`` of shape (n, 2): ``+phi'(r) n`` on ``i`` and ``-phi'(r) n`` on ``j``."""
    x = np.asarray(x, dtype=np.float64)
    n_pts = x.shape[0]
    d, r, p = _separations(x, pairs, box)
    g = np.zeros((n_pts, 2))
    if p.shape[0] == 0:
        return g
    dphi = pair_potential(law, r)[1]
    # phi' is zero beyond rc, so the guard only matters for coincident points (r = 0).
    f = (np.divide(dphi, r, out=np.zeros_like(r), where=r > 0))[:, None] * d
    for c in range(2):
        g[:, c] = np.bincount(p[:, 0], f[:, c], n_pts) - np.bincount(p[:, 1], f[:, c], n_pts)
    return g


def hessian_blocks(
    law: ContactLaw, x: ArrayLike, pairs: ArrayLike, box: ArrayLike
) -> NDArray[np.float64]:
    """Per-pair stiffness ``K = phi'' n n^T + (phi'/r)(I - n n^T)``, shape (M, 2, 2)."""
    d, r, p = _separations(x, pairs, box)
    if p.shape[0] == 0:
        return np.zeros((0, 2, 2))
    _, dphi, d2phi = pair_potential(law, r)
    pos = r > 0
    rinv = np.divide(1.0, r, out=np.zeros_like(r), where=pos)
    nvec = d * rinv[:, None]
    nn = nvec[:, :, None] * nvec[:, None, :]
    return d2phi[:, None, None] * nn + (dphi * rinv)[:, None, None] * (np.eye(2) - nn)


def hessian_coo(
    law: ContactLaw,
    x: ArrayLike,
    pairs: ArrayLike,
    box: ArrayLike,
    index: ArrayLike | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Scalar COO triplets ``(rows, cols, vals)`` of the contact Hessian (duplicates to be summed).

    Interleaved dofs: point ``p``, component ``c`` maps to ``2 * index[p] + c``
    (``index`` defaults to ``arange(n)``). Each pair contributes 16 entries, all pairs
    included (also those beyond ``rc``, with zeros) so the pattern depends only on ``pairs``.
    """
    x = np.asarray(x, dtype=np.float64)
    K = hessian_blocks(law, x, pairs, box)
    p = _pairs(pairs)
    idx = np.arange(x.shape[0], dtype=np.int64) if index is None else np.asarray(index, np.int64)
    comp = np.arange(2, dtype=np.int64)
    di = 2 * idx[p[:, 0]][:, None] + comp  # (M, 2) dofs of point i
    dj = 2 * idx[p[:, 1]][:, None] + comp
    blocks = ((di, di, K), (dj, dj, K), (di, dj, -K), (dj, di, -K))
    shape = K.shape
    rows = np.concatenate([np.broadcast_to(r_[:, :, None], shape).ravel() for r_, _, _ in blocks])
    cols = np.concatenate([np.broadcast_to(c_[:, None, :], shape).ravel() for _, c_, _ in blocks])
    vals = np.concatenate([v.ravel() for _, _, v in blocks])
    return rows, cols, vals


def hessian_csr(
    law: ContactLaw,
    x: ArrayLike,
    pairs: ArrayLike,
    box: ArrayLike,
    index: ArrayLike | None = None,
    n_dofs: int | None = None,
) -> sp.csr_matrix:
    """Contact Hessian as a ``csr_matrix`` of shape ``(n_dofs, n_dofs)``, default ``2 n``."""
    x = np.asarray(x, dtype=np.float64)
    rows, cols, vals = hessian_coo(law, x, pairs, box, index)
    if n_dofs is None:
        n_dofs = 2 * x.shape[0]
    return sp.csr_matrix(sp.coo_matrix((vals, (rows, cols)), shape=(n_dofs, n_dofs)))
