"""LDLᵀ factorisations (MUMPS): kept analysis, work-space retries, the definite shift."""

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from hydrogel_dolfinx.solver.linalg import (
    DirectSolver,
    FactorisationError,
    cholesky_solve,
    definite_shift,
    ldlt_inertia,
)


def _matrix(comm, diagonal, offdiag=-1.0, extra=()):
    """Symmetric tridiagonal matrix, rows split over the ranks; ``extra`` adds (i, j, v)."""
    n = len(diagonal)
    A = PETSc.Mat().createAIJ([n, n], nnz=5, comm=comm)
    A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
    lo, hi = A.getOwnershipRange()
    for i in range(lo, hi):
        A.setValue(i, i, diagonal[i])
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                A.setValue(i, j, offdiag)
    for i, j, v in extra:
        if lo <= i < hi:
            A.setValue(i, j, v)
    A.assemble()
    A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    return A


def _vec(A, value):
    v = A.createVecLeft()
    v.set(value)
    return v


@pytest.mark.parallel
def test_factorisation_out_of_work_space_is_rebuilt_or_reported():
    # ICNTL(14) = -95: MUMPS allocates 5 % of its own estimate, so the factorisation runs
    # out of work space (INFOG(1) = -9), as parallel pivoting sometimes does by itself
    A = _matrix(MPI.COMM_WORLD, np.full(3000, 3.0))
    starved = DirectSolver(MPI.COMM_WORLD, icntl={14: -95}, attempts=1)
    with pytest.raises(FactorisationError, match="INFOG\\(1\\) = -9"):
        starved.factorise(A)
    starved.destroy()
    solver = DirectSolver(MPI.COMM_WORLD, icntl={14: -95})
    solver.factorise(A)
    assert solver.retries > 0
    assert solver.inertia() == (0, 0, A.getSize()[0])
    b = _vec(A, 1.0)
    x = solver.solve(b)
    r = b.duplicate()
    A.mult(x, r)
    r.axpy(-1.0, b)
    # a backward-stable direct solve of a matrix with condition number < 5: residual at
    # round-off of ‖b‖
    assert r.norm() < 1e-12 * b.norm()
    solver.destroy()


@pytest.mark.parallel
def test_analysis_is_kept_while_the_pattern_is_unchanged():
    comm = MPI.COMM_WORLD
    A = _matrix(comm, np.full(200, 3.0))
    solver = DirectSolver(comm)
    solver.factorise(A)
    A.scale(2.0)  # new values, same pattern: numeric factorisation only
    solver.factorise(A)
    assert (solver.symbolic, solver.numeric) == (1, 2)
    x = solver.solve(_vec(A, 1.0))
    expected = cholesky_solve(A, _vec(A, 1.0))  # an independent solver
    assert np.allclose(x.array, expected.array, rtol=1e-13, atol=0)
    # a new non-zero (an added coupling): a fresh analysis, and the right solution
    lo, hi = A.getOwnershipRange()
    for i, j in ((0, 50), (50, 0)):
        if lo <= i < hi:
            A.setValue(i, j, -0.5)
    A.assemble()
    solver.factorise(A)
    assert solver.symbolic == 2
    x = solver.solve(_vec(A, 1.0), x)
    assert np.allclose(x.array, cholesky_solve(A, _vec(A, 1.0)).array, rtol=1e-13, atol=0)
    solver.destroy()


@pytest.mark.parallel
def test_a_factor_replaced_without_the_controls_is_made_again():
    """PETSc may set up a factor of its own (no ICNTL(24), nor ICNTL(13) in parallel, where
    the inertia is then refused): the next factorisation must restore the controls."""
    comm = MPI.COMM_WORLD
    diagonal = np.full(200, 3.0)
    diagonal[7] = -1.0  # one negative pivot, which the inertia must count
    A = _matrix(comm, diagonal, offdiag=-0.5)
    solver = DirectSolver(comm)
    solver.factorise(A)
    pc = solver.ksp.getPC()
    pc.reset()  # what PETSc does on a pattern change it detects itself
    pc.setType("cholesky")
    pc.setFactorSolverType("mumps")
    solver.ksp.setOperators(A, A)
    pc.setUp()
    assert pc.getFactorMatrix().getMumpsIcntl(24) != 1  # the controls are gone
    solver.factorise(A)
    assert solver.rebuilt == 1
    assert all(pc.getFactorMatrix().getMumpsIcntl(k) == v for k, v in solver.controls.items())
    assert solver.inertia() == (1, 0, A.getSize()[0] - 1)
    solver.destroy()


@pytest.mark.parallel
def test_definite_shift_is_just_enough():
    # diag(−1, 2, ...) with unit mass: A + λM is definite exactly for λ > 1; the search
    # returns λ ≥ 1 within its factor √10 (a ×10 bracket and one geometric bisection)
    comm = MPI.COMM_WORLD
    diagonal = np.r_[-1.0, np.full(99, 2.0)]
    A = _matrix(comm, diagonal, offdiag=0.0)
    mass = _vec(A, 1.0)
    solver = DirectSolver(comm)
    solver.factorise(A)
    assert solver.inertia()[0] == 1
    shift = definite_shift(solver, A, mass)
    assert 1.0 < shift < np.sqrt(10.0) * 1.0
    assert solver.inertia() == (0, 0, 100)  # A was left shifted by it, and factorised
    assert ldlt_inertia(A) == (0, 0, 100)
    solver.destroy()


@pytest.mark.parallel
def test_definite_shift_gives_up_when_no_shift_helps():
    # zero mass: no λ changes A, so the search must stop at its cap and report failure,
    # as when a factorisation reports a negative pivot that is not the matrix's
    comm = MPI.COMM_WORLD
    A = _matrix(comm, np.r_[-1.0, np.full(49, 2.0)], offdiag=0.0)
    solver = DirectSolver(comm)
    solver.factorise(A)
    assert definite_shift(solver, A, _vec(A, 0.0)) is None
    # a definite matrix needs no shift
    B = _matrix(comm, np.full(50, 2.0), offdiag=0.0)
    solver.factorise(B)
    assert definite_shift(solver, B, _vec(B, 1.0)) == 0.0
    solver.destroy()
