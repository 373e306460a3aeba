"""The tangent predictor of a compression step: where the equilibrium moves, to first order.

Along the branch of equilibria ``g(x(δ), δ) = 0`` of the affine compression
``x → e^{−δ} x`` (nodes and cell), ``dx/dδ`` is the affine map's derivative plus the
non-affine response ``w`` of the Hessian at the equilibrium,

    H w = −∂g/∂δ |affine,

the same kind of solve as the linear-response μ (with the same factorisation of the state's
Hessian). A step δ then starts from ``affine(δ) + δ w`` instead of the affine map alone; Newton
only corrects the second-order remainder. Where the branch is about to end (a soft mode, a
contact about to open) the prediction can overshoot: the start must be admissible (inside the
J > 1 domain, no interpenetration) and closer to equilibrium than the affine start (a smaller
residual), else its non-affine part is halved, and dropped after a few halvings — the affine
start of the plain protocol.
"""

from __future__ import annotations

import math

import numpy as np

from hydrogel_dolfinx.analysis.shear import affine_response

__all__ = ["CompressionPath", "compression_tangent", "predicted_start"]


class CompressionPath:
    """``strain(e)``: the state held at construction, compressed affinely by ``e^{−e}``."""

    def __init__(self, model):
        self.model = model
        self._u0, self._box0 = model.get_state()

    def strain(self, e: float) -> None:
        self.model.set_state(self._u0, self._box0)
        if e != 0.0:
            s = math.exp(-e)
            self.model.deform_affine([s, s])

    def reset(self) -> None:
        self.model.set_state(self._u0, self._box0)


def compression_tangent(model, h: float = 1e-6) -> np.ndarray:
    """The non-affine response ``w`` (owned entries of ``u``) of the current equilibrium per
    unit compression δ; the state is restored."""
    factor = model.solver.state_factor()
    path = CompressionPath(model)
    try:
        w = factor.solve(affine_response(model.solver, path.strain, h))
        return w.array_r.copy()
    finally:
        path.reset()


def predicted_start(model, step: float, w: np.ndarray | None, halvings: int = 3) -> float:
    """Add ``fraction · step · w`` to the (already compressed) state, with the largest
    fraction of 1, 1/2, ... (``halvings`` times) whose state is admissible and has a smaller
    residual than the affine start; returns the fraction used (0: the affine start, kept).

    The residual test guards against the linear response along a soft mode, which can be
    far larger than the true one (near jamming, or with a stiff contact) and would start
    Newton farther from the equilibrium than the affine map."""
    if w is None:
        return 0.0
    u0 = model.u.x.array.copy()
    affine = model.solver.assemble_residual().norm()
    n_own = w.size
    for k in range(halvings + 1):
        fraction = 0.5**k
        u = u0.copy()
        u[:n_own] += fraction * step * w
        model.set_state(u, model.box)
        if model.solver.admissible() and model.solver.assemble_residual().norm() < affine:
            return fraction
    model.set_state(u0, model.box)
    return 0.0
