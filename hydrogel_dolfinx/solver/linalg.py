"""Every LDLᵀ factorisation, inertia count and eigenmode of the package (MUMPS, SLEPc).

A symmetric matrix ``A`` is factorised ``A = L D Lᵀ`` by MUMPS (PETSc PC ``cholesky``). The
factorisation also gives the inertia (negative, zero, positive pivots of ``D``), which by
Sylvester's law is the inertia of ``A``: how the minimiser tells a minimum from a saddle.

:class:`DirectSolver` owns one KSP and sets the MUMPS controls (``ICNTL``) on its own factor,
never through the global PETSc options database, so no solver sees another's settings. It keeps
the symbolic analysis (ordering, elimination tree) while the matrix object and its non-zero
pattern stay the same; only the numeric factorisation is repeated. Every factorisation is
checked (MUMPS ``INFOG(1)``): one that ran out of work space — in parallel the dynamic
pivoting can outgrow MUMPS's estimate on one run and not on the next — is rebuilt with more
(``ICNTL(14)`` = 100, 200, 400 % extra); any other failure raises :class:`FactorisationError`,
because a failed factor's inertia and solution are garbage (stale pivot counts, an infinite
solution).

Rigid-body modes (free particles, rattlers, the global translation) are zero modes of the
Hessian. :data:`ZERO_MODE_SHIFT` is the mass-weighted floor ``A + s M`` that lifts them above
round-off wherever a factorisation must be definite or an inertia must count only physical
instabilities; it is far below any physical stiffness.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

__all__ = [
    "ZERO_MODE_SHIFT", "DirectSolver", "FactorisationError", "add_scaled_diagonal",
    "cholesky_solve", "definite_shift", "ldlt_inertia", "lowest_eigenpair", "mumps_controls",
    "preallocated_matrix", "release_garbage",
]

ZERO_MODE_SHIFT = 1e-8

# MUMPS INFOG(1) values meaning that a work array (factors, solve, MPI buffers) was too small
_MUMPS_WORKSPACE_ERRORS = frozenset({-8, -9, -11, -12, -14, -15, -17, -20})


class FactorisationError(RuntimeError):
    """The LDLᵀ factorisation (MUMPS) failed, also after the work-space retries."""


def release_garbage(*comms: MPI.Comm) -> None:
    """Destroy the PETSc objects of ``comms`` that Python has let go (collective).

    petsc4py frees an object of a parallel communicator only in a collective cleanup (Python
    may drop it on one rank and not yet on another), so every wrapper a SNES callback
    receives, and with it every Hessian replaced when the contact couplings change, stays
    allocated until this is called: without it a 2-rank compression of 64 particles grew to
    4.9 GB per rank. A DOLFINx vector lives on its index map's communicator, a matrix on
    the mesh's: both are needed. Serial objects are freed at once; there this does nothing."""
    for comm in comms:
        if comm.size > 1:
            PETSc.garbage_cleanup(comm)


def preallocated_matrix(template: PETSc.Mat, pattern, rows, cols) -> PETSc.Mat:
    """A matrix of ``template``'s layout whose pattern is the finalised DOLFINx ``pattern``
    plus the block couplings ``rows``, ``cols`` (global block indices, rows owned here).

    A DOLFINx pattern holds only columns local to the rank (owned or ghost). A contact
    between particles meshed on different ranks couples blocks that are neither; PETSc would
    allocate those entries one by one when the Hessian first reaches them (on 2 ranks,
    36 particles: about 5400 reallocations, 0.25 s instead of 0.05 s for every new matrix).
    Here they are in the pattern from the start."""
    links, offsets = pattern.graph  # rows: owned, then ghost (left to their owners)
    rmap, cmap = pattern.index_map(0), pattern.index_map(1)
    n = rmap.size_local
    size = cmap.size_global
    brow = np.repeat(np.arange(n, dtype=np.int64), np.diff(offsets[: n + 1]))
    bcol = cmap.local_to_global(np.ascontiguousarray(links[: offsets[n]], dtype=np.int32))
    # the added columns are not local, so not in the pattern: only they need deduplicating
    extra = np.unique((np.asarray(rows, dtype=np.int64) - rmap.local_range[0]) * size
                      + np.asarray(cols, dtype=np.int64))
    key = np.sort(np.concatenate([brow * size + bcol, extra]))
    brow, bcol = key // size, key % size
    bs = template.getBlockSize()
    # point row bs·b + a holds the point columns bs·c + k of every block column c of row b
    count = np.bincount(brow, minlength=n)
    length = np.repeat(count, bs)
    first = np.repeat(np.cumsum(count) - count, bs)
    entry = np.repeat(first - (np.cumsum(length) - length), length) + np.arange(length.sum())
    indices = (bs * bcol[entry][:, None] + np.arange(bs)).ravel()
    indptr = np.concatenate([[0], np.cumsum(bs * length)])
    A = PETSc.Mat().create(template.getComm())
    A.setSizes(template.getSizes(), bsize=bs)
    A.setType(template.getType())
    A.setPreallocationCSR((indptr.astype(PETSc.IntType), indices.astype(PETSc.IntType)))
    A.setLGMap(*template.getLGMap())
    return A


def mumps_controls(comm: MPI.Comm) -> dict[int, int]:
    """ICNTL settings every factorisation here needs: null-pivot detection (the inertia
    counts rely on it) and, in parallel, no ScaLAPACK root node (else no global inertia)."""
    controls = {24: 1}
    if comm.size > 1:
        controls[13] = 1
    return controls


def _nonzeros(A: PETSc.Mat) -> float:
    # entries are only ever added to a pattern (PETSc never drops them), so a larger count
    # means a new pattern; the decision must be the same on every rank
    return A.getComm().tompi4py().allreduce(A.getInfo()["nz_allocated"], MPI.SUM)


class DirectSolver:
    """LDLᵀ (MUMPS) solver of symmetric matrices with checked factorisations.

    ``ksp`` is a KSP ``preonly`` + PC ``cholesky``; a SNES can use it (``snes.setKSP``), as
    :meth:`factorise` leaves it set up for the matrix it factorised. ``icntl`` adds MUMPS
    controls to those of :func:`mumps_controls`.
    """

    def __init__(self, comm: MPI.Comm, icntl: dict[int, int] | None = None,
                 attempts: int = 4):
        self.comm = comm
        self.controls = {**mumps_controls(comm), **(icntl or {})}
        self.attempts = attempts
        self.ksp = PETSc.KSP().create(comm)
        self.ksp.setType("preonly")
        self._matrix = 0  # handle of the matrix analysed last (petsc4py wraps anew)
        self._nonzeros = -1.0
        self.symbolic = 0  # analyses done: a diagnostic of the reuse
        self.numeric = 0
        self.retries = 0  # factors rebuilt with more work space
        self.rebuilt = 0  # factors PETSc replaced without our controls, made again
        self._controls = self.controls  # those of the current factor
        self._configure()

    def _configure(self) -> None:
        pc = self.ksp.getPC()
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")

    def _fresh_factor(self, A: PETSc.Mat, controls: dict[int, int]) -> None:
        pc = self.ksp.getPC()
        pc.reset()
        self._configure()
        self.ksp.setOperators(A, A)
        pc.setFactorSetUpSolverType()
        factor = pc.getFactorMatrix()
        for key, value in controls.items():
            factor.setMumpsIcntl(key, value)
        self._controls = controls
        self._matrix, self._nonzeros = A.handle, _nonzeros(A)
        self.symbolic += 1

    def factorise(self, A: PETSc.Mat) -> PETSc.Mat:
        """Factorise ``A`` (numerically only, if ``A`` is the matrix of the last call with the
        same pattern) and return the factor; see the module docstring for the retries."""
        operator = self.ksp.getOperators()[0]
        # a new matrix, a grown pattern, or a KSP whose operator someone else replaced (a
        # SNES sets its own up) needs a new analysis
        if (A.handle != self._matrix or operator.handle != A.handle
                or _nonzeros(A) != self._nonzeros):
            self._fresh_factor(A, self.controls)
        pc = self.ksp.getPC()
        workspace = 50
        for attempt in range(self.attempts):
            pc.setUp()
            self.numeric += 1
            factor = pc.getFactorMatrix()
            if not self._has_controls(factor):
                # PETSc replaced the factor by one of its own (seen on two ranks, where the
                # matrix's nonzero state can change while the allocated count we track does
                # not); without ICNTL(13) its parallel inertia is undefined
                self._fresh_factor(A, self._controls)
                self.rebuilt += 1
                pc.setUp()
                factor = pc.getFactorMatrix()
            info = factor.getMumpsInfog(1)
            if info >= 0 and pc.getFailedReason() == PETSc.PC.FailedReason.NOERROR:
                return factor
            if info not in _MUMPS_WORKSPACE_ERRORS or attempt == self.attempts - 1:
                break
            workspace *= 2
            self.retries += 1
            # PETSc skips every numeric factorisation of a MUMPS instance whose INFOG(1) is
            # negative: only a fresh factor can retry
            self._fresh_factor(A, {**self.controls, 14: workspace})
        self._matrix = 0  # the next call starts afresh
        raise FactorisationError(
            f"LDLᵀ factorisation failed: MUMPS INFOG(1) = {info}, INFOG(2) = "
            f"{factor.getMumpsInfog(2)}, PC failed reason {pc.getFailedReason()}")

    def _has_controls(self, factor: PETSc.Mat) -> bool:
        return all(factor.getMumpsIcntl(k) == v for k, v in self._controls.items())

    def inertia(self) -> tuple[int, int, int]:
        """(negative, zero, positive) pivots of the last factorisation."""
        return tuple(int(k) for k in self.ksp.getPC().getFactorMatrix().getInertia())

    def solve(self, b: PETSc.Vec, x: PETSc.Vec | None = None) -> PETSc.Vec:
        """x = A⁻¹ b with the last factor; raises unless the result is finite."""
        x = b.duplicate() if x is None else x
        self.ksp.solve(b, x)
        reason = self.ksp.getConvergedReason()
        finite = self.comm.allreduce(bool(np.all(np.isfinite(x.array_r))), MPI.LAND)
        if reason <= 0 or not finite:
            raise FactorisationError(f"direct solve failed: KSP reason {reason}, finite {finite}")
        return x

    def destroy(self) -> None:
        self.ksp.destroy()
        self._matrix = 0


def cholesky_solve(A: PETSc.Mat, b: PETSc.Vec) -> PETSc.Vec:
    """x = A⁻¹ b by a one-off :class:`DirectSolver`."""
    solver = DirectSolver(A.getComm().tompi4py())
    try:
        solver.factorise(A)
        return solver.solve(b)
    finally:
        solver.destroy()


def ldlt_inertia(A: PETSc.Mat, icntl: dict[int, int] | None = None) -> tuple[int, int, int]:
    """(negative, zero, positive) pivot counts of the LDLᵀ factorisation of ``A``."""
    solver = DirectSolver(A.getComm().tompi4py(), icntl)
    try:
        solver.factorise(A)
        return solver.inertia()
    finally:
        solver.destroy()


def add_scaled_diagonal(A: PETSc.Mat, diagonal: PETSc.Vec, scale: float,
                        work: PETSc.Vec | None = None) -> None:
    """A ← A + scale · diag(diagonal) (the diagonal is always in the pattern)."""
    work = diagonal.copy() if work is None else diagonal.copy(work)
    work.scale(scale)
    A.setDiagonal(work, addv=PETSc.InsertMode.ADD_VALUES)
    A.assemble()


def definite_shift(solver: DirectSolver, A: PETSc.Mat, mass: PETSc.Vec, hint: float = 0.0,
                   ) -> float | None:
    """An extra λ making ``A + λM`` positive definite, small to a factor ~√10, with ``A`` left
    shifted by it and factorised; ``A`` must already be factorised by ``solver``.

    Returns 0 if ``A`` is definite already, None if no λ up to where ``A + λM`` is
    diagonally dominant (1e6 × max A_ii/M_ii) removes the negative pivots — a pivot that
    cannot be the matrix's, so the caller fails cleanly instead of raising λ forever — or if a
    factorisation fails. The trials are ``hint/√10``, ``hint·√10`` (``hint`` the previous
    correction: successive Newton iterates need similar shifts, and the first trial lets it
    shrink), then ×10 each: one or two factorisations in the usual case. Just enough shift
    keeps the step long along an unstable mode; more would only crawl off a saddle.
    """
    if solver.inertia()[0] == 0:
        return 0.0
    scale = A.getDiagonal().norm(PETSc.NormType.INFINITY) / max(
        mass.norm(PETSc.NormType.INFINITY), 1e-300)
    current = 0.0
    work = mass.duplicate()

    def negatives(extra: float) -> int | None:
        nonlocal current
        add_scaled_diagonal(A, mass, extra - current, work)
        current = extra
        try:
            solver.factorise(A)
        except FactorisationError:
            return None
        return solver.inertia()[0]

    trial = max(hint / np.sqrt(10.0), 1e-8 * scale)
    growth = np.sqrt(10.0) if hint > 0 else 10.0
    while (found := negatives(trial)) is None or found > 0:
        if found is None or trial > 1e6 * scale:
            return None
        trial *= growth
        growth = 10.0
    return trial


def lowest_eigenpair(H: PETSc.Mat, mass: PETSc.Vec, tol: float = 1e-8
                     ) -> tuple[float, PETSc.Vec]:
    """Lowest eigenpair of ``H v = λ M v`` (M = diag(mass); SLEPc, shift-and-invert).

    The target σ is lowered (×10 from ``−1e-8 max H_ii/M_ii``) until ``H − σM`` is positive
    definite (inertia), so the eigenvalue nearest σ is the lowest one. Zero entries of the
    mass (Dirichlet dofs) get a unit mass, which keeps ``M`` definite.
    """
    from slepc4py import SLEPc

    comm = H.getComm().tompi4py()
    scale = H.getDiagonal().norm(PETSc.NormType.INFINITY) / max(
        mass.norm(PETSc.NormType.INFINITY), 1e-300)
    sigma = -1e-8 * scale
    while True:
        shifted = H.duplicate(copy=True)
        add_scaled_diagonal(shifted, mass, -sigma)
        negative = ldlt_inertia(shifted)[0]
        shifted.destroy()
        if negative == 0:
            break
        sigma *= 10.0
    M = H.duplicate()
    M.zeroEntries()
    unit = mass.copy()
    with unit.localForm() as loc:
        loc.array[loc.array == 0.0] = 1.0
    M.setDiagonal(unit)
    M.assemble()
    eps = SLEPc.EPS().create(comm)
    try:
        eps.setOperators(H, M)
        eps.setProblemType(SLEPc.EPS.ProblemType.GHEP)
        eps.setWhichEigenpairs(SLEPc.EPS.Which.TARGET_REAL)
        eps.setTarget(sigma)
        st = eps.getST()
        st.setType(SLEPc.ST.Type.SINVERT)
        ksp = st.getKSP()
        ksp.setType("preonly")
        pc = ksp.getPC()
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")  # H − σM is definite: no inertia needed here
        eps.setDimensions(1)
        eps.setTolerances(tol, 200)
        eps.solve()
        if eps.getConverged() < 1:
            raise RuntimeError("lowest eigenmode did not converge")
        v = H.createVecRight()
        value = eps.getEigenpair(0, v).real
    finally:
        eps.destroy()
        M.destroy()
    return float(value), v
