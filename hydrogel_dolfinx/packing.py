"""Initial configurations of 2D periodic bidisperse hydrogel-disk packings.

Conventions
-----------
* Lengths are in units of the dry radius of the small species (``radius_small = 1``).
* Particle ``k`` has dry radius ``radii[k]`` and is meshed in its dry reference state, a disk
  centred at ``centers[k]``. The simulation starts from the freely swollen state, in which every
  particle is stretched isotropically about its centre by ``stretch = sqrt(J0)``, i.e. its
  swollen radius is ``stretch * radii[k]`` (``J0`` = free-swelling area ratio).
* The cell is the periodic rectangle ``[0, box[0]) x [0, box[1])``. Centres lie inside the cell,
  disks may reach across its boundary; distances use the minimum-image convention.
* Sites of an ``n x n`` square grid with spacing ``s`` are numbered row by row:
  ``k = iy * n + ix``, at ``((ix + 1/2) s, (iy + 1/2) s)``, so ``box = (n s, n s)``.

This module is pure numpy (no DOLFINx / Gmsh) so it can be used to set up and inspect packings
on any rank without the finite-element stack.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hydrogel_dolfinx.periodic import minimum_image

__all__ = ["Packing", "bidisperse_grid", "check_separated"]

# Relative round-off allowance in the gap test, so that exactly touching disks (clearance 0)
# are not reported as overlapping because of floating-point noise.
_GAP_RTOL = 1e-12


@dataclass(frozen=True, eq=False)
class Packing:
    """A periodic packing of disks in the dry reference configuration.

    Attributes:
        centers: ``(N, 2)`` disk centres (identical in the dry and freely swollen states).
        radii: ``(N,)`` dry radii ``r_k``.
        species: ``(N,)`` species index, 0 = small, 1 = large.
        box: ``(2,)`` side lengths of the initial periodic cell, in which the freely swollen
            disks (radius ``stretch * r_k``) do not overlap.
        stretch: isotropic free-swelling stretch ``sqrt(J0)`` of the initial state.

    Arrays are stored as read-only copies; equality is identity (compare fields explicitly).
    """

    centers: npt.NDArray[np.float64]
    radii: npt.NDArray[np.float64]
    species: npt.NDArray[np.int64]
    box: npt.NDArray[np.float64]
    stretch: float

    def __post_init__(self) -> None:
        centers = np.array(self.centers, dtype=np.float64)
        radii = np.array(self.radii, dtype=np.float64)
        species = np.array(self.species, dtype=np.int64)
        box = np.array(self.box, dtype=np.float64)
        if centers.ndim != 2 or centers.shape[1] != 2:
            raise ValueError(f"centers must have shape (N, 2), got {centers.shape}")
        n = centers.shape[0]
        if radii.shape != (n,):
            raise ValueError(f"radii must have shape ({n},), got {radii.shape}")
        if species.shape != (n,):
            raise ValueError(f"species must have shape ({n},), got {species.shape}")
        if box.shape != (2,):
            raise ValueError(f"box must have shape (2,), got {box.shape}")
        if np.any(radii <= 0.0):
            raise ValueError("radii must be > 0")
        if np.any((species != 0) & (species != 1)):
            raise ValueError("species must be 0 (small) or 1 (large)")
        if np.any(box <= 0.0):
            raise ValueError("box side lengths must be > 0")
        if not float(self.stretch) > 0.0:
            raise ValueError(f"stretch must be > 0, got {self.stretch}")
        for name, arr in (
            ("centers", centers),
            ("radii", radii),
            ("species", species),
            ("box", box),
        ):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "stretch", float(self.stretch))

    @property
    def n_particles(self) -> int:
        """Number of particles N."""
        return int(self.radii.shape[0])

    @property
    def dry_area(self) -> float:
        """Total dry area ``sum_k pi r_k^2``."""
        return float(np.pi * np.sum(self.radii**2))

    @property
    def swollen_radii(self) -> npt.NDArray[np.float64]:
        """Radii in the freely swollen initial state, ``stretch * r_k``."""
        return self.stretch * self.radii


def check_separated(
    centers: npt.ArrayLike,
    radii_swollen: npt.ArrayLike,
    box: npt.ArrayLike,
    min_gap: float,
) -> None:
    """Check that periodic disks are separated by at least ``min_gap``.

    The gap between disks k and l is ``|c_k - c_l|_mi - (R_k + R_l)``, where ``|.|_mi`` is the
    minimum-image distance in the rectangular periodic cell ``box`` (the smallest distance over
    all periodic images, obtained by per-axis rounding). A disk must also clear its own images:
    ``min(box) - 2 R_k >= min_gap``.

    Args:
        centers: ``(N, 2)`` centres.
        radii_swollen: ``(N,)`` radii of the disks to test (e.g. the swollen radii).
        box: ``(2,)`` periodic cell side lengths.
        min_gap: required minimum gap (may be 0 for touching disks).

    Raises:
        ValueError: naming the worst offending pair ``k and l`` if any gap is below ``min_gap``.
    """
    c = np.asarray(centers, dtype=np.float64)
    r = np.asarray(radii_swollen, dtype=np.float64)
    b = np.asarray(box, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 2 or r.shape != (c.shape[0],) or b.shape != (2,):
        raise ValueError("centers must be (N, 2), radii_swollen (N,) and box (2,)")
    tol = _GAP_RTOL * float(np.max(b))

    self_gap = float(np.min(b)) - 2.0 * r
    k_self = int(np.argmin(self_gap)) if r.size else 0
    if r.size and self_gap[k_self] < min_gap - tol:
        raise ValueError(
            f"overlapping particles: {k_self} and {k_self} (its own periodic image), "
            f"gap {self_gap[k_self]:.6g} < min_gap {min_gap:.6g}"
        )

    d = c[:, None, :] - c[None, :, :]
    d = minimum_image(d, b)
    gap = np.sqrt(np.einsum("ijk,ijk->ij", d, d)) - (r[:, None] + r[None, :])
    iu, ju = np.triu_indices(c.shape[0], k=1)
    if iu.size == 0:
        return
    gaps = gap[iu, ju]
    bad = gaps < min_gap - tol
    if np.any(bad):
        w = int(np.argmin(gaps))
        raise ValueError(
            f"overlapping particles: {int(iu[w])} and {int(ju[w])} have gap {gaps[w]:.6g} "
            f"< min_gap {min_gap:.6g} ({int(np.count_nonzero(bad))} offending pair(s))"
        )


def bidisperse_grid(
    n: int,
    *,
    seed: int = 0,
    j0: float,
    radius_small: float = 1.0,
    ratio: float = 1.4,
    clearance: float = 0.5,
    jitter: float = 0.0,
) -> Packing:
    """50:50 bidisperse disks on an ``n x n`` square grid in a periodic square cell.

    ``N = n^2`` particles; ``floor(N/2)`` are large (dry radius ``ratio * radius_small``), the
    rest small. Species are assigned to sites by ``default_rng(seed).permutation``; the same
    generator then draws the jitter, so the species layout does not depend on ``jitter``.

    Site spacing ``s = 2 sqrt(j0) r_large + clearance`` (the worst grid-neighbour pair, two
    large disks, then has gap ``clearance`` when freely swollen) and ``box = (n s, n s)``.
    With ``jitter > 0`` each site is displaced by ``U(-jitter, jitter)`` per axis; since a
    neighbour gap shrinks by at most ``2 jitter``, ``jitter <= clearance / 4`` keeps every
    swollen gap ``>= clearance / 2`` (checked again with :func:`check_separated`).

    Args:
        n: number of sites per side (``n >= 2``).
        seed: seed for species assignment and jitter.
        j0: free-swelling area ratio ``J0 > 1``; the initial stretch is ``sqrt(j0)``.
        radius_small: dry radius of the small species.
        ratio: dry radius ratio large / small (``> 0``).
        clearance: minimum gap between freely swollen grid neighbours (``>= 0``).
        jitter: amplitude of the random site displacement, ``0 <= jitter <= clearance / 4``.
    """
    if int(n) != n or n < 2:
        raise ValueError(f"n must be >= 2 (integer), got {n}")
    n = int(n)
    if not j0 > 1.0:
        raise ValueError(f"j0 must be > 1 (free-swelling area ratio), got {j0}")
    if not ratio > 0.0:
        raise ValueError(f"ratio must be > 0, got {ratio}")
    if not radius_small > 0.0:
        raise ValueError(f"radius_small must be > 0, got {radius_small}")
    if not clearance >= 0.0:
        raise ValueError(f"clearance must be >= 0, got {clearance}")
    if not jitter >= 0.0:
        raise ValueError(f"jitter must be >= 0, got {jitter}")
    if jitter > 0.25 * clearance:
        raise ValueError(
            f"jitter must be <= clearance/4 = {0.25 * clearance:.6g} to keep swollen disks "
            f"separated by clearance/2, got {jitter}"
        )

    n_particles = n * n
    n_large = n_particles // 2
    stretch = float(np.sqrt(j0))
    r_small = float(radius_small)
    r_large = float(ratio) * r_small
    spacing = 2.0 * stretch * max(r_small, r_large) + clearance
    side = n * spacing

    rng = np.random.default_rng(seed)
    layout = np.zeros(n_particles, dtype=np.int64)
    layout[:n_large] = 1
    species = rng.permutation(layout)
    radii = np.where(species == 1, r_large, r_small)

    ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    centers = spacing * (np.column_stack([ix.ravel(), iy.ravel()]) + 0.5)
    if jitter > 0.0:
        # |displacement| <= clearance/4 < spacing/2, so centres stay inside the cell.
        centers = centers + rng.uniform(-jitter, jitter, size=centers.shape)

    box = np.array([side, side])
    check_separated(centers, stretch * radii, box, 0.5 * clearance)
    return Packing(centers=centers, radii=radii, species=species, box=box, stretch=stretch)
