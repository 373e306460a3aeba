"""Bringing a packing to a given osmotic pressure by rescaling its cell.

Each trial rescales every node and the cell affinely, ``x → e^{s} x``, and re-equilibrates;
``s`` follows the secant on (ln L, Π), started from the monolith's slope
``dΠ/d ln L = −2K`` (2D: Π changes with the area, ln A = 2 ln L). Used to compare meshes or
contact models at equal Π, the way the paper compares at equal Π.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hydrogel_dolfinx.monolith import compression_modulus

__all__ = ["PressureMatch", "match_pressure"]


@dataclass(frozen=True)
class PressureMatch:
    converged: bool  # every solve converged and |Π/target − 1| ≤ tol
    iterations: int  # Newton iterations of all solves
    rescales: int
    reason: int  # SNES reason of the last solve
    pressure: float


def match_pressure(model, target: float, tol: float = 1e-4, max_rescales: int = 8
                   ) -> PressureMatch:
    """Equilibrate ``model`` and rescale its cell until Π = ``target`` to ``tol`` (relative)."""
    if not target > 0:
        raise ValueError(f"target pressure must be > 0, got {target}")
    result = model.equilibrate()
    iterations = result.iterations
    lnL = [0.0]
    p = [model.observables()["pressure"] if result.converged else np.nan]
    for _ in range(max_rescales):
        if not result.converged or abs(p[-1] / target - 1.0) <= tol:
            break
        if len(p) == 1:
            J = model.config.j0 / model.observables()["phi"]
            slope = -2.0 * float(compression_modulus(J, model.config.n_omega, model.config.chi))
        else:
            slope = (p[-1] - p[-2]) / (lnL[-1] - lnL[-2])
        step = (target - p[-1]) / slope
        model.deform_affine([np.exp(step)] * 2)
        lnL.append(lnL[-1] + step)
        result = model.equilibrate()
        iterations += result.iterations
        p.append(model.observables()["pressure"] if result.converged else np.nan)
    converged = bool(result.converged and abs(p[-1] / target - 1.0) <= tol)
    return PressureMatch(converged, iterations, len(p) - 1, int(result.reason), float(p[-1]))
