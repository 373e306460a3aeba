"""A homogeneous Flory–Rehner block under a prescribed affine boundary displacement.

The unit square (dry) is meshed, its interior nodes displaced by a smooth distortion so the
mesh is irregular, and the boundary held at ``x = F_b X`` with

    F_b = λ diag(1 + ε, 1 − ε),   λ = sqrt(J0/φ).

The exact solution is the affine map, so the FE stress must reproduce the monolith formulas
(:mod:`hydrogel_dolfinx.monolith`) to solver precision — a check of the whole pipeline
(energy, residual, Jacobian, SNES, measurement) that does not use those formulas.
"""

from __future__ import annotations

import numpy as np
from dolfinx import fem, mesh
from mpi4py import MPI

from hydrogel_dolfinx.analysis.measure import Measurement, StateProbe
from hydrogel_dolfinx.material import deformation_gradient, flory_rehner_energy
from hydrogel_dolfinx.monolith import free_swelling_ratio, j_from_phi, validate_material
from hydrogel_dolfinx.solver.domain import JacobianDomain, energy_measure
from hydrogel_dolfinx.solver.minimiser import Equilibrium, SolveResult

__all__ = ["Block", "distorted_unit_square", "solve_block"]


def distorted_unit_square(comm: MPI.Comm, n: int, amplitude: float = 0.2) -> mesh.Mesh:
    """Unit square of n × n × 2 triangles, interior nodes moved by a smooth field.

    The distortion ``δ = a/n · sin(πx) sin(πy) (sin 3πy, cos 2πx)`` vanishes on the boundary
    and is a function of position only, so the mesh is the same on any number of ranks.
    """
    if n < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    msh = mesh.create_unit_square(comm, n, n, diagonal=mesh.DiagonalType.crossed)
    x = msh.geometry.x
    bump = amplitude / n * np.sin(np.pi * x[:, 0]) * np.sin(np.pi * x[:, 1])
    dx = bump * np.sin(3 * np.pi * x[:, 1])
    dy = bump * np.cos(2 * np.pi * x[:, 0])
    x[:, 0] += dx
    x[:, 1] += dy
    return msh


class Block:
    """The homogeneous block at volume fraction φ, equilibrated on construction.

    :meth:`strain` applies the axial shear ``x → diag(1 + e, 1 − e) x`` to the equilibrium
    state *and* to the boundary data, :meth:`reset` returns to it — the interface
    :mod:`hydrogel_dolfinx.analysis` uses to measure the shear modulus.
    """

    def __init__(self, n_omega: float, phi: float, *, chi: float = 0.0, n: int = 6,
                 degree: int = 1, comm: MPI.Comm = MPI.COMM_WORLD, atol: float = 1e-11):
        validate_material(n_omega, chi, 2)
        J = float(j_from_phi(phi, n_omega, chi))  # validates φ ∈ (0, J0)
        lam = np.sqrt(J)
        msh = distorted_unit_square(comm, n)
        V = fem.functionspace(msh, ("Lagrange", degree, (2,)))
        self.u = fem.Function(V, name="u")
        self.g = fem.Function(V)
        self.g.interpolate(lambda x: (lam - 1.0) * x[:2])
        msh.topology.create_connectivity(1, 2)
        facets = mesh.exterior_facet_indices(msh.topology)
        self.bc = fem.dirichletbc(self.g, fem.locate_dofs_topological(V, 1, facets))
        # start with the interior off the exact solution, by less than the distance to J = 1
        self.u.interpolate(
            lambda x: (lam - 1.0) * (x[:2] + 0.25 * np.sin(np.pi * x[0]) * np.sin(np.pi * x[1]))
        )
        self.bc.set(self.u.x.array)
        dx = energy_measure(msh, degree)
        energy = flory_rehner_energy(deformation_gradient(self.u), n_omega, chi) * dx
        self.domain = JacobianDomain(self.u)
        self.solver = Equilibrium(self.u, energy, bcs=[self.bc], items=[self.domain], atol=atol)
        self.result = self.solver.solve().raise_if_failed()
        self.probe = StateProbe(self.u, n_omega, chi, free_swelling_ratio(n_omega, chi), dx=dx,
                                domain=self.domain)
        self.X = V.tabulate_dof_coordinates()[:, :2].copy()
        self._u0 = self.u.x.array.copy()
        self._g0 = self.g.x.array.copy()

    def measurement(self) -> Measurement:
        return self.probe.measurement()

    def strain(self, e: float) -> None:
        G = np.array([1.0 + e, 1.0 - e])
        for f, ref in ((self.u, self._u0), (self.g, self._g0)):
            x = self.X + ref.reshape(-1, 2)
            f.x.array[:] = (x * G - self.X).ravel()
            f.x.scatter_forward()
        self.solver.refresh()

    def reset(self) -> None:
        self.strain(0.0)


def solve_block(
    n_omega: float,
    phi: float,
    *,
    chi: float = 0.0,
    shear: float = 0.0,
    n: int = 6,
    degree: int = 1,
    comm: MPI.Comm = MPI.COMM_WORLD,
    atol: float = 1e-11,
) -> tuple[Measurement, SolveResult]:
    """Equilibrium of the block at volume fraction φ and axial shear ε; returns its stress."""
    block = Block(n_omega, phi, chi=chi, n=n, degree=degree, comm=comm, atol=atol)
    if shear == 0.0:
        return block.measurement(), block.result
    block.strain(shear)
    result = block.solver.solve().raise_if_failed()
    return block.measurement(), result
