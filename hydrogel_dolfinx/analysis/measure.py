"""Volume-averaged measurements of a deformed gel state (network only, contact excluded).

    A_gel = Σ ∫ J dX                          current gel area (skin and voids excluded)
    σ̄     = (1/A_gel) Σ ∫ P Fᵀ dX             mean Cauchy stress of the network
    Π     = −tr σ̄ / d                         osmotic pressure
    φ     = Σ ∫ J0(X) dX / A_gel              J0 the free-swelling ratio of the local material
    λ₁/λ₂ = max over cells of the ratio of the largest to the smallest principal stretch of F

The stretch ratio is 1 in free swelling and in any isotropic compression: it measures how far
the most distorted element is from an isotropic state. Under a high load it grows in a few
surface elements where a facet ends at a pore, which is where the packing's equilibrium
branch ends (README, Results, "High pressure").

With uniform material, φ = J0 A_dry / A_gel. ∫ P Fᵀ dX = ∫ J σ dX is the Cauchy stress integrated
over the current configuration, so σ̄ is the exact area average of σ over the gel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from hydrogel_dolfinx import jit
from hydrogel_dolfinx.material import deformation_gradient, flory_rehner_energy, kirchhoff_stress
from hydrogel_dolfinx.solver.domain import JacobianDomain, jacobian_points
from hydrogel_dolfinx.solver.items import DomainError

__all__ = ["Measurement", "StateProbe"]


@dataclass(frozen=True)
class Measurement:
    gel_area: float
    dry_area: float
    stress: np.ndarray  # (d, d) mean Cauchy stress
    phi: float
    energy_elastic: float
    min_J: float
    max_stretch_ratio: float = float("nan")

    @property
    def pressure(self) -> float:
        return float(-np.trace(self.stress) / self.stress.shape[0])

    @property
    def shear_stress(self) -> float:
        """σ_s = (σ̄xx − σ̄yy)/2."""
        return float(0.5 * (self.stress[0, 0] - self.stress[1, 1]))

    @property
    def mean_J(self) -> float:
        return self.gel_area / self.dry_area


class StateProbe:
    """Compiled forms measuring a state ``u``; ``j0`` is a number or a DG0 function.
    ``domain``: the :class:`~hydrogel_dolfinx.solver.domain.JacobianDomain` of ``u`` whose
    J > 1 test the measurement needs (one is made if not given)."""

    def __init__(self, u: fem.Function, n_omega, chi, j0, *, dx: ufl.Measure | None = None,
                 domain: JacobianDomain | None = None):
        mesh = u.function_space.mesh
        self.comm = mesh.comm
        self.u = u
        self.d = mesh.geometry.dim
        dx = dx or ufl.dx(domain=mesh)
        F = deformation_gradient(u)
        J = ufl.det(F)
        tau = kirchhoff_stress(F, n_omega, chi)
        self._area = jit.form(J * dx)
        self._dry = jit.form(fem.Constant(mesh, 1.0) * dx)
        self._j0 = jit.form(j0 * dx if not isinstance(j0, float | int) else fem.Constant(
            mesh, float(j0)) * dx)
        self._tau = [[jit.form(tau[i, j] * dx) for j in range(self.d)] for i in range(self.d)]
        self._energy = jit.form(flory_rehner_energy(F, n_omega, chi) * dx)
        degree = u.function_space.ufl_element().embedded_superdegree
        self.domain = JacobianDomain(u) if domain is None else domain
        self._F_expr = jit.expression(F, jacobian_points(degree))
        tdim = mesh.topology.dim
        self._cells = np.arange(mesh.topology.index_map(tdim).size_local, dtype=np.int32)
        self._mesh = mesh

    def _sum(self, form) -> float:
        return float(self.comm.allreduce(fem.assemble_scalar(form), MPI.SUM))

    def min_J(self) -> float:
        self.domain.update(self.u)  # u may have been edited without the solver's refresh
        return self.domain.min_J()

    def stretch_ratios(self) -> np.ndarray:
        """λ_max/λ_min of F per owned cell (the largest over the cell's monitored points)."""
        F = self._F_expr.eval(self._mesh, self._cells).reshape(-1, self.d, self.d)
        if not F.size:
            return np.zeros(0)
        s = np.linalg.svd(F, compute_uv=False)
        return (s[:, 0] / s[:, -1]).reshape(self._cells.size, -1).max(axis=1)

    def max_stretch_ratio(self) -> float:
        """Largest λ_max/λ_min of F over the monitored points of all cells (global)."""
        r = self.stretch_ratios()
        return float(self.comm.allreduce(float(r.max()) if r.size else 1.0, MPI.MAX))

    def measurement(self) -> Measurement:
        """Evaluate at the current ``u``; raises DomainError if J ≤ 1 anywhere."""
        min_J = self.min_J()
        if not min_J > 1.0:
            raise DomainError(
                f"state outside the Flory–Rehner domain: min J = {min_J:.6g} ≤ 1 (the gel "
                "would be at or below its dry volume, or an element is inverted)"
            )
        area = self._sum(self._area)
        stress = np.array([[self._sum(f) for f in row] for row in self._tau]) / area
        values = dict(
            gel_area=area,
            dry_area=self._sum(self._dry),
            stress=stress,
            phi=self._sum(self._j0) / area,
            energy_elastic=self._sum(self._energy),
            min_J=min_J,
            max_stretch_ratio=self.max_stretch_ratio(),
        )
        if not all(np.all(np.isfinite(v)) for v in values.values()):
            raise DomainError(f"non-finite measurement {values}")
        return Measurement(**values)
