"""Exact reference for a homogeneous (monolithic) Flory–Rehner gel under isotropic load.

With ``F = λ I`` in ``d`` dimensions, ``J = λ^d`` and energy per dry volume (NkT = 1)

    W(J) = ½ d (J^{2/d} − 1) − ln J + (1/NΩ) (J − 1) [ln(1 − 1/J) + χ/J],

the Cauchy stress is isotropic, ``σ = s(J) I``, with the mean stress

    s(J) = (J^{2/d} − 1)/J + (1/NΩ) [ln(1 − 1/J) + 1/J + χ/J²].

Derived quantities (all *Cauchy*; the paper's eq. (3) is the Kirchhoff form J·s(J)):

    Π(J) = −s(J)                          osmotic pressure, > 0 for J < J0
    K(J) = J ds/dJ
         = (2/d − 1) J^{2/d − 1} + 1/J + (1/NΩ) [1/(J (J − 1)) − 2χ/J²]
    μ(J) = J^{2/d − 1}                    tangent shear modulus (1 in 2D, J^{−1/3} in 3D)
    s(J0) = 0                             free swelling,   φ = J0/J.

All functions are vectorised over ``J`` and validate their parameters.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

__all__ = [
    "mean_stress",
    "osmotic_pressure",
    "compression_modulus",
    "shear_modulus",
    "free_swelling_ratio",
    "energy_density",
    "phi_from_j",
    "j_from_phi",
    "validate_material",
    "monolith_table",
]


def validate_material(n_omega: float, chi: float = 0.0, d: int = 2) -> None:
    """Raise ``ValueError`` naming the offending parameter."""
    if d not in (2, 3):
        raise ValueError(f"dimension d must be 2 or 3, got {d!r}")
    if not np.all(np.isfinite(n_omega)) or np.any(np.asarray(n_omega) <= 0):
        raise ValueError(f"n_omega (NΩ) must be finite and > 0, got {n_omega!r}")
    if not np.all(np.isfinite(chi)):
        raise ValueError(f"chi must be finite, got {chi!r}")


def _as_swollen(J) -> np.ndarray:
    J = np.asarray(J, dtype=float)
    if np.any(~(J > 1.0)):
        raise ValueError(
            "J must be > 1: the Flory–Rehner mixing energy is undefined at or below the dry "
            f"volume (got min J = {np.min(J)!r})"
        )
    return J


def energy_density(J, n_omega: float, chi: float = 0.0, d: int = 2) -> np.ndarray:
    """W(J) per dry volume for isotropic swelling ``F = J^{1/d} I``."""
    validate_material(n_omega, chi, d)
    J = _as_swollen(J)
    elastic = 0.5 * d * (J ** (2.0 / d) - 1.0) - np.log(J)
    return elastic + (J - 1.0) * (np.log1p(-1.0 / J) + chi / J) / n_omega


def mean_stress(J, n_omega: float, chi: float = 0.0, d: int = 2) -> np.ndarray:
    """Cauchy mean stress s(J) = tr σ / d of the isotropically swollen monolith."""
    validate_material(n_omega, chi, d)
    J = _as_swollen(J)
    return (J ** (2.0 / d) - 1.0) / J + (np.log1p(-1.0 / J) + 1.0 / J + chi / J**2) / n_omega


def osmotic_pressure(J, n_omega: float, chi: float = 0.0, d: int = 2) -> np.ndarray:
    """Π(J) = −s(J) (Cauchy), positive when the gel is compressed below free swelling."""
    return -mean_stress(J, n_omega, chi, d)


def compression_modulus(J, n_omega: float, chi: float = 0.0, d: int = 2) -> np.ndarray:
    """K(J) = J ds/dJ of the Cauchy mean stress."""
    validate_material(n_omega, chi, d)
    J = _as_swollen(J)
    elastic = (2.0 / d - 1.0) * J ** (2.0 / d - 1.0) + 1.0 / J
    return elastic + (1.0 / (J * (J - 1.0)) - 2.0 * chi / J**2) / n_omega


def shear_modulus(J, d: int = 2) -> np.ndarray:
    """Tangent shear modulus of the monolith, μ = J^{2/d − 1} (independent of NΩ, χ)."""
    validate_material(1.0, 0.0, d)
    J = _as_swollen(J)
    return J ** (2.0 / d - 1.0)


def free_swelling_ratio(n_omega: float, chi: float = 0.0, d: int = 2) -> float:
    """J0 with s(J0) = 0; among several roots (large χ), the one of least energy W(J)."""
    validate_material(n_omega, chi, d)
    if np.ndim(n_omega) or np.ndim(chi):
        raise ValueError("free_swelling_ratio takes scalar n_omega and chi")
    # s → −∞ as J → 1⁺ and s → +∞ as J → ∞ (d = 3: s ~ J^{−1/3}·… stays > 0 far out), so
    # a log-spaced scan brackets every root; brentq then polishes to machine precision.
    grid = 1.0 + np.logspace(-12, 8, 4001)
    s = mean_stress(grid, n_omega, chi, d)
    sign_change = np.nonzero(np.sign(s[:-1]) != np.sign(s[1:]))[0]
    if sign_change.size == 0:
        raise ValueError(f"no free-swelling state for n_omega={n_omega!r}, chi={chi!r}")

    def s_scalar(J: float) -> float:
        return float(mean_stress(J, n_omega, chi, d))

    roots = [
        brentq(s_scalar, grid[k], grid[k + 1], xtol=1e-15, rtol=4 * np.finfo(float).eps)
        for k in sign_change
    ]
    # a stable free state has ds/dJ > 0 (K > 0); pick the one of least energy
    stable = [J for J in roots if compression_modulus(J, n_omega, chi, d) > 0]
    return float(min(stable, key=lambda J: float(energy_density(J, n_omega, chi, d))))


def phi_from_j(J, n_omega: float, chi: float = 0.0, d: int = 2) -> np.ndarray:
    """φ = J0 / J."""
    J = _as_swollen(J)
    return free_swelling_ratio(n_omega, chi, d) / J


def j_from_phi(phi, n_omega: float, chi: float = 0.0, d: int = 2) -> np.ndarray:
    """J = J0 / φ for φ in (0, J0); φ ≥ J0 would need J ≤ 1 (denser than dry)."""
    j0 = free_swelling_ratio(n_omega, chi, d)
    phi = np.asarray(phi, dtype=float)
    if np.any(~np.isfinite(phi)) or np.any(phi <= 0) or np.any(phi >= j0):
        raise ValueError(
            f"phi must lie in (0, J0) = (0, {j0:.6g}) for n_omega={n_omega:g}: "
            f"got {phi!r} (phi >= J0 would compress the gel to or below its dry volume)"
        )
    return j0 / phi


def monolith_table(n_omega: float, phi, chi: float = 0.0, d: int = 2) -> dict[str, np.ndarray]:
    """Columns φ, J, Π, K, Π/K, μ of the monolith at the given volume fractions."""
    J = j_from_phi(phi, n_omega, chi, d)
    pressure = osmotic_pressure(J, n_omega, chi, d)
    modulus = compression_modulus(J, n_omega, chi, d)
    return {
        "phi": np.asarray(phi, dtype=float),
        "J": J,
        "pressure": pressure,
        "K": modulus,
        "pressure_over_K": pressure / modulus,
        "mu": shear_modulus(J, d) * np.ones_like(J),
    }
