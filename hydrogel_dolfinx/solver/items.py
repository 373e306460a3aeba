"""Terms of the total energy that are not a UFL form, as the minimiser sees them.

The minimiser (:class:`~hydrogel_dolfinx.solver.minimiser.Equilibrium`) minimises
``E(u) = ∫ W dX + Σ_items E_item(u)``. An item contributes its energy, gradient and Hessian
(node-pair contact, the barrier contact), or only restricts where ``u`` may go (the J > 1
domain of the gel): ``max_step`` shortens a Newton step before the line search, and
``admissible`` marks states outside the model, whose energy is then +∞.
"""

from __future__ import annotations

from typing import Protocol

from dolfinx import fem
from petsc4py import PETSc

__all__ = ["DomainError", "EnergyItem", "admissible", "pattern_key", "violations"]


class DomainError(RuntimeError):
    """A state outside the model: an item's ``admissible`` is False (e.g. J ≤ 1, an inverted
    element, interpenetrating particles)."""


class EnergyItem(Protocol):
    """What the minimiser calls on each item (all collective over the mesh communicator)."""

    def update(self, u: fem.Function) -> None:
        """Called whenever ``u`` holds a new state (ghosts updated)."""

    def energy(self) -> float:
        """Global energy at the last ``update`` (the same value on every rank)."""

    def add_residual(self, b: PETSc.Vec) -> None:
        """Add the gradient to the owned entries of ``b`` (global indices)."""

    def add_jacobian(self, A: PETSc.Mat) -> None:
        """Add the Hessian to owned rows of the assembled matrix ``A`` (ADD_VALUES)."""

    def insert_sparsity(self, pattern) -> None:
        """Insert the couplings the Hessian can need into an unfinished sparsity pattern."""

    def max_step(self, u: fem.Function, du: fem.Function) -> float:
        """Largest fraction α ∈ (0, 1] of the step ``u + α du`` the item accepts."""

    # optional: ``admissible() -> bool`` (default True), ``violation() -> str`` (why not),
    # ``pattern_version: int`` (changes when the couplings of ``insert_sparsity`` change),
    # ``remote_couplings() -> (rows, cols)`` (global block indices, rows owned here: the
    # couplings to blocks not local to this rank, which a sparsity pattern cannot hold)


def admissible(items) -> bool:
    """Every item's own condition holds at its last ``update``."""
    return all(getattr(item, "admissible", lambda: True)() for item in items)


def violations(items) -> str:
    """Why the state is not admissible, item by item."""
    reasons = []
    for item in items:
        if not getattr(item, "admissible", lambda: True)():
            describe = getattr(item, "violation", None)
            reasons.append(describe() if describe else type(item).__name__)
    return "; ".join(reasons)


def pattern_key(items) -> tuple:
    """Changes exactly when some item's Hessian couplings change (a new matrix is needed)."""
    return tuple(getattr(item, "pattern_version", 0) for item in items)
