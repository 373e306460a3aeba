"""The J > 1 domain of the gel as a solver item: the fraction to the boundary, exactly."""

import numpy as np
import pytest
from dolfinx import fem
from mpi4py import MPI

from hydrogel_dolfinx.block import distorted_unit_square
from hydrogel_dolfinx.solver.domain import JacobianDomain, fraction_to_boundary


def _det(F):
    return F[..., 0, 0] * F[..., 1, 1] - F[..., 0, 1] * F[..., 1, 0]


@pytest.mark.parametrize("floor", [1.0, 0.0])
def test_fraction_to_the_boundary_is_the_first_crossing(floor):
    # along F0 + αG the determinant is a quadratic in α: the returned α/τ must be its first
    # root above 0 (or α = 1 when there is none before it), checked against dense sampling
    rng = np.random.default_rng(4)
    tau = 0.9
    hits = 0
    for _ in range(200):
        F0 = np.eye(2) * 1.6 + 0.2 * rng.standard_normal((2, 2))
        G = rng.standard_normal((2, 2)) * rng.uniform(0.1, 3.0)
        if not _det(F0) > floor:
            continue
        alpha = fraction_to_boundary(F0[None], G[None], tau, floor)
        a = np.linspace(0.0, alpha / tau, 20001)
        assert np.all(_det(F0 + a[:, None, None] * G) > floor - 1e-12)  # never crossed
        if alpha < 1.0:  # and it is the crossing: just past α/τ the floor is reached
            hits += 1
            assert _det(F0 + (alpha / tau) * (1 + 1e-9) * G) <= floor + 1e-8
    assert hits > 20  # both cases occur


@pytest.mark.parallel
def test_a_step_that_would_invert_cells_is_cut_to_the_boundary():
    comm = MPI.COMM_WORLD
    mesh = distorted_unit_square(comm, 4)
    V = fem.functionspace(mesh, ("Lagrange", 1, (2,)))
    u, du = fem.Function(V), fem.Function(V)
    u.interpolate(lambda x: 0.5 * x[:2])  # F = 1.5 I, J = 2.25
    du.interpolate(lambda x: -1.2 * x[:2] + 0.1 * np.sin(4 * x[:2]))  # J would drop below 1
    domain = JacobianDomain(u, tau=0.9)
    domain.update(u)
    assert domain.admissible() and domain.min_J() == pytest.approx(2.25)
    alpha = domain.max_step(u, du)
    assert 0 < alpha < 1
    u0 = u.x.array.copy()
    for fraction, inside in ((1.0, True), (1.0 / 0.9 * 1.001, False)):
        u.x.array[:] = u0 + fraction * alpha * du.x.array
        u.x.scatter_forward()
        domain.update(u)
        assert domain.admissible() == inside
    assert "min J" in domain.violation()
