"""Taylor test of an Equilibrium's energy, residual and Hessian along one direction."""

import numpy as np


def taylor_rates(eq, at, direction, hs) -> tuple[np.ndarray, np.ndarray]:
    """Convergence rates of |E(h) − E0 − h g·d| and ‖g(h) − g0 − h H d‖ as h halves.

    ``at(h)`` puts the state at u0 + h d; ``direction`` is a PETSc vector laid out like the
    residual. Both remainders are O(h²) when g = ∇E and H = ∇g: rates ≈ 2.
    """
    at(0.0)
    E0 = eq.energy()
    g0 = eq.assemble_residual().copy()
    Hd = g0.duplicate()
    eq.assemble_hessian().mult(direction, Hd)
    slope = g0.dot(direction)
    rE, rg = [], []
    for h in hs:
        at(h)
        rE.append(abs(eq.energy() - E0 - h * slope))
        g = eq.assemble_residual().copy()
        g.axpy(-1.0, g0)
        g.axpy(-h, Hd)
        rg.append(g.norm())
    rate = [np.log2(np.array(r[:-1]) / np.array(r[1:])) for r in (rE, rg)]
    return rate[0], rate[1]
