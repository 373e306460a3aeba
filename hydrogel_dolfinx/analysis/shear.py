"""Tangent shear modulus of an equilibrium state, by a strain step and by linear response.

The axial shear ``x → (1 + ε) x, y → (1 − ε) y`` is applied to every node and to the cell
(or the boundary data); with the network shear stress ``σ_s = (σ̄xx − σ̄yy)/2``

    μ = dσ_s / (2 dε)

so that the monolith gives μ = 1 exactly (2D).

* **Strain step** (the paper's route): apply ε, re-equilibrate, ``μ = Δσ_s/(2ε)``.
* **Linear response**: no re-equilibration. Along the affine path the residual changes by
  ``b = dR/dε`` (central difference of the residual, *not* of a solution); the non-affine
  response ``w`` solves ``H w = −b`` with the equilibrium Hessian ``H`` (one factorisation),
  and ``μ`` is the derivative of σ_s along ``affine(ε) + ε w`` (central difference again).
  Both differences are taken at ``h = 1e-6``, where their truncation error (O(h²)) and
  round-off (O(ε_mach/h)) are both far below 1e-6 relative.

Both leave the state as they found it: compression can continue from the unsheared state.
The object measured needs ``solver`` (an :class:`~hydrogel_dolfinx.solver.Equilibrium`),
``measurement()`` (with ``shear_stress``), ``strain(e)`` and ``reset()``; :class:`PackingStrain`
adapts a :class:`~hydrogel_dolfinx.model.PackingModel`, :class:`~hydrogel_dolfinx.block.Block`
has them itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from petsc4py import PETSc

from hydrogel_dolfinx.solver.linalg import ZERO_MODE_SHIFT

__all__ = ["PackingStrain", "ShearResult", "affine_response", "shear_columns",
           "shear_modulus_linear", "shear_modulus_step", "sheared_equilibrium"]


@dataclass(frozen=True)
class ShearResult:
    mu: float
    shear_stress: float  # σ_s of the unsheared state (residual shear stress)
    iterations: int = 0  # SNES iterations of the re-equilibration (step route)
    response: np.ndarray | None = None  # non-affine response per unit ε (linear route)


class PackingStrain:
    """``strain(e)``/``reset()`` for a packing: nodes and cell mapped from the state held at
    construction."""

    def __init__(self, model):
        self.model = model
        self.solver = model.solver
        self._u0, self._box0 = model.get_state()
        self._moved = False  # the model holds the state of construction (its Hessian is kept)

    def measurement(self):
        return self.model.probe.measurement()

    def strain(self, e: float) -> None:
        self.model.set_state(self._u0, self._box0)
        if e != 0.0:
            self.model.deform_affine([1.0 + e, 1.0 - e])
        self._moved = True

    def reset(self) -> None:
        if self._moved:
            self.model.set_state(self._u0, self._box0)
            self._moved = False


def sheared_equilibrium(target, eps: float, response: np.ndarray | None = None):
    """Re-equilibrate ``target`` at the axial strain ε and restore it (also on failure).
    With ``response`` (the linear route's non-affine response per unit ε, owned entries) the
    solve starts from the affine strain plus ε times it, where admissible: Newton then only
    corrects the second-order remainder.

    Returns ``(result, measurement, du)``: the SolveResult, the Measurement of the sheared
    equilibrium and its increment ``du = u(ε) − u(0)`` in the layout of ``u.x.array``
    (ghosts and the affine part included). Raises RuntimeError if the solve does not
    converge: no sheared state is ever reported from an unconverged solve."""
    if not eps > 0:
        raise ValueError(f"eps must be > 0, got {eps}")
    target.reset()
    u0 = target.solver.u.x.array.copy()
    try:
        target.strain(eps)
        if response is not None:
            _add_response(target, eps * response)
        result = target.solver.solve()
        if not result.converged:
            raise RuntimeError(
                f"sheared state did not converge (SNES reason {result.reason}, residual "
                f"{result.residual_norm:.3e}); no modulus or increment is reported")
        measurement = target.measurement()
        du = target.solver.u.x.array - u0
    finally:
        target.reset()
    return result, measurement, du


def _add_response(target, du: np.ndarray) -> None:
    """u += du on the owned entries, kept only if the state stays admissible."""
    u = target.solver.u
    before = u.x.array.copy()
    u.x.array[: du.size] += du
    u.x.scatter_forward()
    target.solver.refresh()
    if not target.solver.admissible():
        u.x.array[:] = before
        target.solver.refresh()


def shear_modulus_step(target, eps: float = 1e-4, response: np.ndarray | None = None
                       ) -> ShearResult:
    """μ = Δσ_s/(2ε) after re-equilibrating at strain ε (started from ``response``, see
    :func:`sheared_equilibrium`)."""
    target.reset()
    s0 = target.measurement().shear_stress
    result, sheared, _ = sheared_equilibrium(target, eps, response)
    return ShearResult(mu=(sheared.shear_stress - s0) / (2.0 * eps), shear_stress=s0,
                       iterations=result.iterations)


def shear_columns(model, eps: float | None, shear_stress: float) -> dict:
    """The μ columns of a compression row: ``mu_linear`` and ``mu_step`` (strain ε), on a
    copy of the state (left unchanged). A failed measurement is NaN, never a number;
    ``eps=None`` measures nothing."""
    nan = float("nan")
    if eps is None:
        return {"mu_step": nan, "mu_linear": nan, "shear_wall_s": 0.0,
                "shear_stress": shear_stress}
    t0 = time.perf_counter()
    target = PackingStrain(model)
    response = None
    try:
        linear = shear_modulus_linear(target)
        mu_linear, response = linear.mu, linear.response
    except RuntimeError:  # the factorisation of H failed (FactorisationError)
        mu_linear = nan
    try:  # from the linear response: only the second-order remainder to correct
        mu_step = shear_modulus_step(target, eps, response).mu
    except RuntimeError:  # the sheared state did not converge (e.g. a rearrangement)
        mu_step = nan
    return {"mu_step": mu_step, "mu_linear": mu_linear, "shear_stress": shear_stress,
            "shear_wall_s": time.perf_counter() - t0}


def _residual_copy(solver) -> PETSc.Vec:
    return solver.assemble_residual().copy()


def affine_response(solver, strain, h: float = 1e-6) -> PETSc.Vec:
    """b = −dR/dε along an affine path ``strain(e)`` (state left strained): the right-hand
    side of H w = b, whose solution is the non-affine response per unit ε. Central difference
    at ``h`` (truncation O(h²) and round-off O(ε_mach/h), both ≪ 1e-6 relative)."""
    strain(+h)
    b = _residual_copy(solver)
    strain(-h)
    b.axpy(-1.0, solver.assemble_residual())
    b.scale(-1.0 / (2.0 * h))
    return b


def shear_modulus_linear(target, h: float = 1e-6,
                         zero_mode_shift: float = ZERO_MODE_SHIFT) -> ShearResult:
    """μ from one solve with the equilibrium Hessian (see the module docstring)."""
    solver = target.solver
    target.reset()
    s0 = target.measurement().shear_stress
    # rattlers and the global translation: the shift keeps H invertible
    factor = solver.state_factor(zero_mode_shift)
    try:
        w = factor.solve(affine_response(solver, target.strain, h))
        stresses = []
        for e in (+h, -h):
            target.strain(e)
            u = solver.u
            n_own = w.getLocalSize()
            u.x.array[:n_own] += e * w.array_r
            u.x.scatter_forward()
            solver.refresh()
            stresses.append(target.measurement().shear_stress)
    finally:
        target.reset()
    mu = (stresses[0] - stresses[1]) / (4.0 * h)
    if not np.isfinite(mu):
        raise RuntimeError("linear-response modulus is not finite")
    return ShearResult(mu=mu, shear_stress=s0, response=w.array_r.copy())
