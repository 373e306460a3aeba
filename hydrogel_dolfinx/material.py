"""Flory–Rehner hyperelasticity in UFL, with per-cell material parameters.

Energy per unit *dry* volume (NkT = 1), ``F = I + ∇u`` with ``u`` measured from the dry mesh:

    W(F) = ½ [F:F − d − 2 ln J] + (1/NΩ) (J − 1) [ln((J − 1)/J) + χ/J],   J = det F.

W is defined for J > 1 only. First Piola ``P = ∂W/∂F``; Cauchy ``σ = J⁻¹ P Fᵀ``.
NΩ and χ may be constants, numbers or DG0 functions (one value per cell), so two species, or
a core and a shell of one particle, can differ.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import ufl

__all__ = [
    "deformation_gradient",
    "flory_rehner_energy",
    "first_piola",
    "cauchy_stress",
    "kirchhoff_stress",
    "cellwise_parameters",
]


def deformation_gradient(u) -> ufl.core.expr.Expr:
    """F = I + ∇u."""
    d = u.ufl_shape[0]
    return ufl.Identity(d) + ufl.grad(u)


def flory_rehner_energy(F, n_omega, chi=0.0) -> ufl.core.expr.Expr:
    """W(F; NΩ, χ) per dry volume, in units of NkT; valid for d = 2 and d = 3."""
    d = F.ufl_shape[0]
    if d not in (2, 3):
        raise ValueError(f"dimension d must be 2 or 3, got {d}")
    J = ufl.det(F)
    elastic = 0.5 * (ufl.inner(F, F) - d - 2.0 * ufl.ln(J))
    mixing = (J - 1.0) * (ufl.ln((J - 1.0) / J) + chi / J) / n_omega
    return elastic + mixing


def first_piola(F, n_omega, chi=0.0) -> ufl.core.expr.Expr:
    """P = ∂W/∂F, by symbolic differentiation of :func:`flory_rehner_energy`."""
    F = ufl.variable(F)
    return ufl.diff(flory_rehner_energy(F, n_omega, chi), F)


def kirchhoff_stress(F, n_omega, chi=0.0) -> ufl.core.expr.Expr:
    """τ = J σ = P Fᵀ (integrated over the dry body it is the Cauchy stress integrated over
    the current one)."""
    return first_piola(F, n_omega, chi) * F.T


def cauchy_stress(F, n_omega, chi=0.0) -> ufl.core.expr.Expr:
    """σ = J⁻¹ P Fᵀ."""
    return kirchhoff_stress(F, n_omega, chi) / ufl.det(F)


def cellwise_parameters(mesh, cell_tags, values: Mapping[int, tuple[float, float]]):
    """DG0 functions (NΩ, χ) filled from cell tags: ``values[tag] = (n_omega, chi)``.

    Every tag present in ``cell_tags`` must be given, and NΩ must be > 0, so that no cell is
    left with an undefined energy.
    """
    from dolfinx import fem
    from mpi4py import MPI

    comm = mesh.comm
    local_tags = np.unique(cell_tags.values)
    present = np.unique(np.concatenate(comm.allgather(local_tags)))
    missing = sorted(set(present.tolist()) - set(int(k) for k in values))
    if missing:
        raise ValueError(f"material values missing for cell tags {missing}")
    for tag, (n_omega, chi) in values.items():
        if not (np.isfinite(n_omega) and n_omega > 0):
            raise ValueError(f"n_omega (NΩ) must be > 0 for cell tag {tag}, got {n_omega!r}")
        if not np.isfinite(chi):
            raise ValueError(f"chi must be finite for cell tag {tag}, got {chi!r}")

    Q = fem.functionspace(mesh, ("DG", 0))
    n_omega_fn = fem.Function(Q, name="n_omega")
    chi_fn = fem.Function(Q, name="chi")
    n_omega_fn.x.array[:] = np.nan  # untagged cells would surface as NaN, never silently
    chi_fn.x.array[:] = 0.0
    dofmap = Q.dofmap.list[:, 0]
    for tag, (n_omega, chi) in values.items():
        cells = cell_tags.find(tag)
        n_omega_fn.x.array[dofmap[cells]] = n_omega
        chi_fn.x.array[dofmap[cells]] = chi
    n_omega_fn.x.scatter_forward()
    chi_fn.x.scatter_forward()
    n_local = mesh.topology.index_map(mesh.topology.dim).size_local
    untagged = comm.allreduce(int(np.isnan(n_omega_fn.x.array[dofmap[:n_local]]).sum()), MPI.SUM)
    if untagged:
        raise ValueError(f"{untagged} cells carry no cell tag: every cell needs a material")
    return n_omega_fn, chi_fn
