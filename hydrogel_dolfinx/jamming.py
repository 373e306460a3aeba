"""Compression of the free-swollen particles up to jamming, as rigid soft disks (pure numpy).

Below jamming the particles carry no load, so each keeps its free-swollen circular shape and
the quasi-static compression is a purely geometric problem: disks of radius

    a_k = sqrt(J0) r_k + rc/2

(rc the node-pair contact cut-off, so two disks touch exactly where node pairs begin to
interact) are compressed in the periodic cell until they jam. Each step scales the cell and
the centres, then minimises the harmonic overlap energy

    U = Σ_{pairs} ½ (1 − d_kl/σ_kl)²   for d_kl < σ_kl = a_k + a_l   (minimum image)

with L-BFGS. Solving the FE problem through this stage instead would spend its effort on a
degenerate landscape (a continuum of force-free states, barely touching contacts, buckling
chains of the initial grid) whose result is exactly this: circles at the positions where the
disk packing jams. The FE compression starts from the jammed disks, just past jamming
(mean overlap ``overlap`` of σ), where the contact network is rigid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from hydrogel_dolfinx.periodic import minimum_image

__all__ = ["JammedDisks", "jam_disks", "overlap_energy"]


@dataclass(frozen=True)
class JammedDisks:
    centers: np.ndarray  # (N, 2)
    box: np.ndarray  # (2,)
    scale: float  # box / initial box
    energy_per_disk: float
    mean_overlap: float  # ⟨1 − d/σ⟩ over overlapping pairs
    n_contacts: int
    n_rattlers: int  # disks with fewer than 3 contacts
    steps: int


def _all_pairs(n: int) -> np.ndarray:
    # every pair: N is at most a few hundred particles, and a fixed list cannot go stale
    # while L-BFGS moves the disks
    i, j = np.triu_indices(n, k=1)
    return np.column_stack([i, j])


def overlap_energy(x: np.ndarray, radii: np.ndarray, box: np.ndarray, pairs: np.ndarray):
    """U and ∂U/∂x for the harmonic overlap law above."""
    if pairs.size == 0:
        return 0.0, np.zeros_like(x), pairs, np.zeros(0)
    d = minimum_image(x[pairs[:, 0]] - x[pairs[:, 1]], box)
    r = np.linalg.norm(d, axis=1)
    sigma = radii[pairs[:, 0]] + radii[pairs[:, 1]]
    h = np.clip(1.0 - r / sigma, 0.0, None)
    U = 0.5 * float(np.sum(h * h))
    # dU/dx_k = −h/σ · d/r
    coef = np.where(r > 0, -h / (sigma * np.where(r > 0, r, 1.0)), 0.0)
    f = coef[:, None] * d
    grad = np.zeros_like(x)
    np.add.at(grad, pairs[:, 0], f)
    np.add.at(grad, pairs[:, 1], -f)
    return U, grad, pairs, h


def _relax(s: np.ndarray, radii: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, float]:
    """Minimise U over reduced coordinates s = x/box at fixed box."""
    pairs = _all_pairs(radii.size)

    def fun(flat):
        x = flat.reshape(-1, 2) * box
        U, g, _, _ = overlap_energy(x, radii, box, pairs)
        return U, (g * box).ravel()

    res = minimize(fun, s.ravel(), jac=True, method="L-BFGS-B",
                   options={"maxiter": 20000, "ftol": 1e-300, "gtol": 1e-14})
    return res.x.reshape(-1, 2), float(res.fun)


def jam_disks(centers, radii, box, *, overlap: float = 1e-2, unjammed_energy: float = 1e-16,
              step: float = 0.02, max_steps: int = 5000) -> JammedDisks:
    """Compress disks from ``centers`` (a non-overlapping start) until jammed, then past jamming
    until the mean overlap of touching pairs reaches ``overlap`` (fraction of σ)."""
    radii = np.asarray(radii, dtype=float)
    box0 = np.asarray(box, dtype=float)
    if not 0 < overlap < 0.2:
        raise ValueError(f"overlap must lie in (0, 0.2), got {overlap}")
    s = np.asarray(centers, dtype=float) / box0
    n = radii.size
    scale, steps = 1.0, 0
    # 1. bracket jamming: largest scale with U > 0 after relaxation
    while True:
        steps += 1
        if steps > max_steps:
            raise RuntimeError("disk compression did not jam within max_steps")
        trial = scale * (1.0 - step)
        s_trial, U = _relax(s, radii, trial * box0)
        if U / n > unjammed_energy:
            if step < 1e-5:
                break
            step *= 0.5  # jammed: refine the approach
            continue
        s, scale = s_trial, trial
    # 2. compress past jamming until the mean overlap reaches the target
    s_j, scale_j = s, scale
    factor = 1.0 - 0.5 * overlap
    for _ in range(200):
        steps += 1
        trial = scale_j * factor
        s_t, U = _relax(s_j, radii, trial * box0)
        x = s_t * trial * box0
        _, _, pairs, h = overlap_energy(x, radii, trial * box0, _all_pairs(n))
        touching = h > 0
        mean_h = float(h[touching].mean()) if touching.any() else 0.0
        s_j, scale_j = s_t, trial
        if mean_h >= overlap:
            break
        factor = 1.0 - 0.5 * (overlap - mean_h)
    contacts = pairs[touching]
    z = np.bincount(contacts.ravel(), minlength=n)
    return JammedDisks(
        centers=s_j * scale_j * box0,
        box=scale_j * box0,
        scale=scale_j,
        energy_per_disk=U / n,
        mean_overlap=mean_h,
        n_contacts=int(contacts.shape[0]),
        n_rattlers=int(np.sum(z < 3)),
        steps=steps,
    )
