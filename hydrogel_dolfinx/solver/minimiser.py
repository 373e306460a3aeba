"""Energy minimisation with PETSc SNES: UFL elastic energy plus extra "items" (e.g. contact).

The total energy is ``E(u) = ∫ W dX + Σ_items E_item(u)``. SNES Newton solves ∇E = 0 with the
Jacobian ``H = ∇²E`` and these safeguards that make it robust on packings:

* **Proximal (Levenberg–Marquardt) shift.** The linear system is ``(H + λ M) δ = −∇E`` with
  ``M`` the lumped (dry) mass matrix and ``λ = c ‖∇E‖ min(1, ‖∇E‖/g_ref)``. Free particles,
  rattlers and the global translation are zero modes of ``H``; far from equilibrium the
  shift bounds their step by ``~1/(c·area)``; it vanishes like ``‖∇E‖²`` at convergence, so
  the converged state is an exact stationary point and soft modes (a particle's rotation
  against frictionless facets) are not slowed down: the local rate stays quadratic. If the
  factorisation ``LDLᵀ`` (MUMPS) shows negative pivots, the shift grows until the matrix is
  positive definite, so every step is a descent step.
* **Saddles.** :meth:`Equilibrium.lowest_mode` gives the direction of negative curvature
  (SLEPc) so a protocol can leave a saddle (e.g. a straight chain of disks that buckles).
* **Fraction to the boundary.** Before the line search, the step is shortened so that
  ``J = det F`` stays above 1 everywhere (exact for P1 in 2D: ``J`` is quadratic along the
  step); items can shorten it further (contact: no pair distance is more than halved).
* **Energy line search, then residual polish.** Phase 1 backtracks on the energy (a domain
  error, J ≤ 1, is an infinite energy); it also carries soft modes (a particle leaving a
  contact) to their end. Once the energy decrease of a step drops below round-off, its line
  search stalls and phase 2 finishes with plain Newton steps (no inertia correction) under a
  residual-norm line search; whether the point reached is a minimum is then checked by the
  caller with :meth:`Equilibrium.inertia`.

Every LDLᵀ factorisation goes through :func:`factorise`, which retries MUMPS with more work
space when its estimate was short (in parallel the dynamic pivoting can outgrow it on one run
and not the next) and otherwise fails loudly: a failed factor's inertia and solution are
garbage (stale pivot counts, an infinite solution), never a result.

A solve is accepted only if SNES's converged reason is positive at the absolute residual
tolerance ``atol`` (ℓ² norm of the nodal force vector, in NkT × dry length).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import ufl
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

__all__ = [
    "DomainError", "EnergyItem", "Equilibrium", "FactorisationError", "SolveResult",
    "ENERGY_QUADRATURE", "cholesky_solve", "cholesky_solver", "energy_measure", "factorise",
    "jacobian_points", "ldlt_inertia", "node_points",
]


class DomainError(RuntimeError):
    """A state outside the domain of the Flory–Rehner energy (J ≤ 1 or an inverted element)."""


class FactorisationError(RuntimeError):
    """The LDLᵀ factorisation (MUMPS) failed, also after the work-space retries."""


class EnergyItem(Protocol):
    """A term of the total energy that is not a UFL form (e.g. node-pair contact)."""

    def update(self, u: fem.Function) -> None:
        """Called whenever ``u`` holds a new state (ghosts updated)."""

    def energy(self) -> float:
        """Global energy at the last ``update`` (same value on every rank)."""

    def add_residual(self, b: PETSc.Vec) -> None:
        """Add the gradient to the owned entries of ``b`` (global indices)."""

    def add_jacobian(self, A: PETSc.Mat) -> None:
        """Add the Hessian to owned rows of the assembled matrix ``A`` (ADD_VALUES)."""

    def insert_sparsity(self, pattern) -> None:
        """Insert the couplings the Hessian needs into an unfinished sparsity pattern."""

    def max_step(self, u: fem.Function, du: fem.Function) -> float:
        """Largest fraction α ∈ (0, 1] of the step ``u + α du`` the item accepts."""

    def admissible(self) -> bool:
        """False if the state at the last ``update`` is outside the model (e.g. overlapping
        particles); the energy is then +inf. Optional: items without it are always valid."""


@dataclass
class SolveResult:
    converged: bool
    reason: int
    iterations: int
    residual_norm: float
    energy: float
    min_J: float
    wall_s: float
    negative_curvature: int = 0  # Newton iterations that met negative curvature
    inertia: tuple[int, int, int] | None = None
    shifts: list[float] = field(default_factory=list)
    phase_iterations: tuple[int, int] = (0, 0)

    def raise_if_failed(self) -> SolveResult:
        if not self.converged:
            raise RuntimeError(
                f"equilibrium not reached: SNES reason {self.reason} after {self.iterations} "
                f"iterations, residual {self.residual_norm:.3e}"
            )
        return self


# quadrature degree of the energy on P1 / P2 triangles: P1 has a constant integrand (one
# point is exact); P2 has F linear in the cell, and degree 4 integrates its polynomial parts
# exactly. The energy is defined where it is evaluated, so J > 1 is required at these points.
ENERGY_QUADRATURE = {1: 1, 2: 4}


def energy_measure(mesh, degree: int) -> ufl.Measure:
    """``dx`` with the quadrature of :data:`ENERGY_QUADRATURE` for Lagrange ``degree``."""
    return ufl.dx(domain=mesh, metadata={"quadrature_degree": ENERGY_QUADRATURE[degree]})


def jacobian_points(degree: int) -> np.ndarray:
    """Reference points where J > 1 is required: the energy's quadrature points (for P1 the
    midpoint, J being constant)."""
    import basix

    return basix.make_quadrature(basix.CellType.triangle, ENERGY_QUADRATURE[degree])[0]


def node_points(degree: int) -> np.ndarray:
    """The Lagrange nodes of a P2 triangle, where J > 0 is required (no inverted element);
    J can come closer to 1 there than anywhere the energy looks."""
    if degree == 1:
        return np.zeros((0, 2))
    return np.array([[0, 0], [1, 0], [0, 1], [0.5, 0], [0.5, 0.5], [0, 0.5]], dtype=float)


def _fraction_to_boundary(F0: np.ndarray, G: np.ndarray, tau: float, floor: float = 1.0
                          ) -> float:
    """Largest α ≤ 1 with det(F0 + α' G) > floor for all α' ≤ α/τ (2D, vectorised over
    points).

    det(F0 + αG) − floor = c0 + c1 α + c2 α² with c0 = det F0 − floor > 0.
    """
    if F0.size == 0:
        return 1.0
    c0 = F0[:, 0, 0] * F0[:, 1, 1] - F0[:, 0, 1] * F0[:, 1, 0] - floor
    c1 = F0[:, 0, 0] * G[:, 1, 1] + F0[:, 1, 1] * G[:, 0, 0] - F0[:, 0, 1] * G[:, 1, 0]
    c1 = c1 - F0[:, 1, 0] * G[:, 0, 1]
    c2 = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] * G[:, 1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = c1 * c1 - 4.0 * c2 * c0
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        r1 = np.where(np.abs(c2) > 1e-300, (-c1 - sq) / (2 * c2), -c0 / c1)
        r2 = np.where(np.abs(c2) > 1e-300, (-c1 + sq) / (2 * c2), np.inf)
    roots = np.concatenate([r1, r2])
    roots = roots[np.isfinite(roots) & (roots > 0)]
    alpha_max = roots.min() if roots.size else np.inf
    return float(min(1.0, tau * alpha_max))


# MUMPS INFOG(1) values meaning that a work array (factors, solve, MPI buffers) was too small
_MUMPS_WORKSPACE_ERRORS = frozenset({-8, -9, -11, -12, -14, -15, -17, -20})


def mumps_controls(comm: MPI.Comm) -> dict[int, int]:
    """ICNTL settings every factorisation here needs: null-pivot detection (the inertia
    counts rely on it) and, in parallel, no ScaLAPACK root node (else no global inertia)."""
    controls = {24: 1}
    if comm.size > 1:
        controls[13] = 1
    return controls


def _mumps_cholesky(ksp: PETSc.KSP, icntl: dict[int, int]) -> None:
    """Make the PC of ``ksp`` a MUMPS Cholesky with the controls of :func:`mumps_controls`
    and ``icntl``."""
    pc = ksp.getPC()
    pc.setType("cholesky")
    pc.setFactorSolverType("mumps")
    pc.setFactorSetUpSolverType()
    factor = pc.getFactorMatrix()
    for key, value in {**mumps_controls(ksp.getComm()), **icntl}.items():
        factor.setMumpsIcntl(key, value)


def _fresh_factor(ksp: PETSc.KSP, workspace: int) -> None:
    A, P = ksp.getOperators()
    ksp.getPC().reset()
    ksp.setOperators(A, P)
    _mumps_cholesky(ksp, {14: workspace})
    prefix = ksp.getOptionsPrefix()
    if prefix:  # options under the prefix would override the direct setting
        PETSc.Options(prefix)["mat_mumps_icntl_14"] = workspace


def factorise(ksp: PETSc.KSP, attempts: int = 4) -> PETSc.Mat:
    """Numerically factorise the operator of ``ksp`` (Cholesky, MUMPS) and return the factor.

    On a work-space error the factor is rebuilt with ICNTL(14) (the % added to MUMPS's
    estimate) at 100, 200, 400 %: a fresh factor is needed, as PETSc skips every numeric
    factorisation of a MUMPS instance whose INFOG(1) is negative. Any other failure, or
    running out of attempts, raises :class:`FactorisationError`.
    """
    pc = ksp.getPC()
    workspace = 50
    for attempt in range(attempts):
        pc.setUp()
        factor = pc.getFactorMatrix()
        info = factor.getMumpsInfog(1)
        if info >= 0 and pc.getFailedReason() == PETSc.PC.FailedReason.NOERROR:
            return factor
        if info not in _MUMPS_WORKSPACE_ERRORS or attempt == attempts - 1:
            break
        workspace *= 2
        _fresh_factor(ksp, workspace)
    raise FactorisationError(
        f"LDLᵀ factorisation failed: MUMPS INFOG(1) = {info}, INFOG(2) = "
        f"{factor.getMumpsInfog(2)}, PC failed reason {pc.getFailedReason()}")


def cholesky_solver(A: PETSc.Mat, icntl: dict[int, int] | None = None,
                    attempts: int = 4) -> PETSc.KSP:
    """A direct LDLᵀ solver (MUMPS) of the symmetric ``A``, factorised by
    :func:`factorise`; ``icntl`` adds MUMPS controls to those of :func:`mumps_controls`."""
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOperators(A, A)
    ksp.setType("preonly")
    _mumps_cholesky(ksp, icntl or {})
    try:
        factorise(ksp, attempts)
    except FactorisationError:
        ksp.destroy()
        raise
    return ksp


def cholesky_solve(A: PETSc.Mat, b: PETSc.Vec) -> PETSc.Vec:
    """x = A⁻¹ b by :func:`cholesky_solver`; raises :class:`FactorisationError` unless the
    solve succeeded with a finite x."""
    ksp = cholesky_solver(A)
    x = b.duplicate()
    try:
        ksp.solve(b, x)
        reason = ksp.getConvergedReason()
    finally:
        ksp.destroy()
    finite = A.getComm().tompi4py().allreduce(bool(np.all(np.isfinite(x.array_r))), MPI.LAND)
    if reason <= 0 or not finite:
        x.destroy()
        raise FactorisationError(f"direct solve failed: KSP reason {reason}, finite {finite}")
    return x


def ldlt_inertia(A: PETSc.Mat) -> tuple[int, int, int]:
    """(negative, zero, positive) pivot counts of the LDLᵀ factorisation of ``A``."""
    ksp = cholesky_solver(A)
    result = ksp.getPC().getFactorMatrix().getInertia()
    ksp.destroy()
    return tuple(int(k) for k in result)


class Equilibrium:
    """Minimise ``∫ energy_density dX + Σ items`` over ``u`` with PETSc SNES.

    Args:
        u: displacement from the dry reference (initial guess; holds the result).
        energy_density: UFL integrand (energy per dry volume); the form is ``energy·dx``
            unless ``energy_form`` (a UFL form) is given instead.
        bcs: Dirichlet conditions (u satisfies them on entry).
        items: non-UFL energy terms.
        atol: absolute tolerance on ‖∇E‖₂.
        polish_atol: phase 2 takes over only if the energy line search stalls (round-off)
            below this residual; a stall above it is a failure.
        shift_factor: c in λ = c ‖∇E‖ min(1, ‖∇E‖/g_ref) (0 disables the proximal shift).
        shift_reference: g_ref, the residual below which the shift decays quadratically.
        max_it: Newton iterations per phase.
        prefix: PETSc options prefix (unique per instance).
    """

    _count = 0

    def __init__(
        self,
        u: fem.Function,
        energy_form: ufl.Form,
        *,
        bcs: Sequence[fem.DirichletBC] = (),
        items: Sequence[EnergyItem] = (),
        atol: float = 1e-9,
        polish_atol: float = 1e-5,
        shift_factor: float = 1.0,
        shift_reference: float = 1.0,
        max_it: int = 100,
        tau: float = 0.9,
        prefix: str | None = None,
        monitor=None,
    ):
        if atol <= 0:
            raise ValueError(f"atol must be > 0, got {atol}")
        self.u = u
        self.bcs = list(bcs)
        self.items = list(items)
        self.atol = atol
        self.polish_atol = max(polish_atol, atol)
        self.shift_factor = shift_factor
        self.shift_reference = shift_reference
        self.zero_mode_shift = 1e-8
        self.max_it = max_it
        self.tau = tau
        self.monitor = monitor
        Equilibrium._count += 1
        self.prefix = prefix or f"hydrogel_eq{Equilibrium._count}_"

        V = u.function_space
        mesh = V.mesh
        self.comm = mesh.comm
        self.gdim = mesh.geometry.dim
        v = ufl.TestFunction(V)
        du = ufl.TrialFunction(V)
        residual = ufl.derivative(energy_form, u, v)
        self._E = fem.form(energy_form)
        self._F = fem.form(residual)
        self._J = fem.form(ufl.derivative(residual, u, du))

        # J = det F monitored at points of every local cell (owned + ghost cells are harmless)
        tdim = mesh.topology.dim
        self._cells = np.arange(mesh.topology.index_map(tdim).size_local, dtype=np.int32)
        degree = V.ufl_element().embedded_superdegree
        points = jacobian_points(degree)
        self._step = fem.Function(V)
        self._gradu = fem.Expression(ufl.grad(u), points)
        self._gradw = fem.Expression(ufl.grad(self._step), points)
        self._nodes = None  # P2: J > 0 at the nodes too
        if degree > 1:
            nodes = node_points(degree)
            self._nodes = (fem.Expression(ufl.grad(u), nodes),
                           fem.Expression(ufl.grad(self._step), nodes))
        self._mesh = mesh

        # lumped dry mass: the metric of the proximal shift, zero on Dirichlet dofs
        ones = ufl.as_vector([1.0] * self.gdim)
        self._mass = fem_petsc.assemble_vector(fem.form(ufl.inner(ones, v) * ufl.dx))
        self._mass.ghostUpdate(PETSc.InsertMode.ADD, PETSc.ScatterMode.REVERSE)
        fem_petsc.set_bc(self._mass, self.bcs, alpha=0.0)
        self._shift_vec = self._mass.duplicate()

        self._b = fem_petsc.create_vector(V)
        self._x = u.x.petsc_vec.copy()
        self._A = None
        self.shifts: list[float] = []
        self.negative_curvature_seen = 0  # phase-1 Jacobians that needed the inertia fix
        self._last_correction = 0.0
        self._linear_failed = False
        self.last_inertia: tuple[int, int, int] | None = None

    # -- state and evaluation ---------------------------------------------------------------
    def _set_state(self, x: PETSc.Vec) -> None:
        x.copy(self.u.x.petsc_vec)
        self.u.x.scatter_forward()
        self.refresh()

    def refresh(self) -> None:
        """Tell the items that ``u`` changed (call after editing ``u`` by hand)."""
        for item in self.items:
            item.update(self.u)

    def min_J(self) -> float:
        """Smallest J = det F over the monitored points of all cells (global)."""
        F = self._gradu.eval(self._mesh, self._cells) + np.eye(self.gdim)
        local = np.linalg.det(F).min() if F.size else np.inf
        return float(self.comm.allreduce(local, MPI.MIN))

    def _min_J_nodes(self) -> float:
        if self._nodes is None:
            return np.inf
        F = self._nodes[0].eval(self._mesh, self._cells) + np.eye(self.gdim)
        local = np.linalg.det(F).min() if F.size else np.inf
        return float(self.comm.allreduce(local, MPI.MIN))

    def admissible(self) -> bool:
        """Inside the domain: J > 1 where the energy is evaluated, no inverted element (P2:
        J > 0 at the nodes), and every item's own condition holds."""
        if not self.min_J() > 1.0 or not self._min_J_nodes() > 0.0:
            return False
        return all(getattr(item, "admissible", lambda: True)() for item in self.items)

    def energy(self) -> float:
        """Total energy at the current ``u``; +inf outside the domain (J ≤ 1, or an item's
        state not admissible, e.g. interpenetrating particles)."""
        if not self.admissible():
            return np.inf
        e = self.comm.allreduce(fem.assemble_scalar(self._E), MPI.SUM)
        e += sum(item.energy() for item in self.items)
        return float(e) if np.isfinite(e) else np.inf

    def assemble_residual(self, b: PETSc.Vec | None = None) -> PETSc.Vec:
        """∇E at the current ``u`` (Dirichlet rows: u − g)."""
        b = self._b if b is None else b
        with b.localForm() as loc:
            loc.set(0.0)
        fem_petsc.assemble_vector(b, self._F)
        fem_petsc.apply_lifting(b, [self._J], bcs=[self.bcs], x0=[self.u.x.petsc_vec], alpha=-1.0)
        b.ghostUpdate(PETSc.InsertMode.ADD, PETSc.ScatterMode.REVERSE)
        for item in self.items:
            item.add_residual(b)
        fem_petsc.set_bc(b, self.bcs, x0=self.u.x.petsc_vec, alpha=-1.0)
        b.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        return b

    def create_matrix(self) -> PETSc.Mat:
        """Matrix with the form's pattern plus every item's couplings."""
        pattern = fem.create_sparsity_pattern(self._J)
        for item in self.items:
            item.insert_sparsity(pattern)
        pattern.finalize()
        A = fem_petsc.create_matrix(self._J) if not self.items else None
        if A is None:
            from dolfinx.cpp.la.petsc import create_matrix

            A = create_matrix(self.comm, pattern)
        # pairs whose nodes are not both local to this rank, or that appear after the pattern
        # was made, are added by PETSc's own allocation
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        return A

    def assemble_hessian(self, A: PETSc.Mat | None = None) -> PETSc.Mat:
        """∇²E at the current ``u`` (no shift); Dirichlet rows are identity rows."""
        A = self.create_matrix() if A is None else A
        A.zeroEntries()
        fem_petsc.assemble_matrix(A, self._J, self.bcs, diag=1.0)
        # a flush, not a final assembly: a final one would squeeze out the preallocated
        # contact couplings before the items fill them, and every one would then malloc
        A.assemble(PETSc.Mat.AssemblyType.FLUSH)
        for item in self.items:
            item.add_jacobian(A)
        A.assemble()
        return A

    # -- SNES callbacks -----------------------------------------------------------------------
    def _objective(self, snes, x) -> float:
        self._set_state(x)
        return self.energy()

    def _function(self, snes, x, b) -> None:
        self._set_state(x)
        self.assemble_residual(b)

    def _jacobian(self, snes, x, A, P) -> None:
        self._set_state(x)
        self.assemble_hessian(A)
        fnorm = snes.getFunctionNorm()
        shift = self.shift_factor * fnorm * min(1.0, fnorm / self.shift_reference)
        # a floor far below any physical stiffness lifts the numerically zero rigid modes
        # (rattlers, global translation), so that round-off in them is not taken for
        # negative curvature; the same floor defines "negative" in :meth:`inertia` users
        shift = max(shift, self.zero_mode_shift)
        if shift > 0:
            self._add_shift(A, shift)
        self.shifts.append(shift)
        # factorise here, so that a failed factorisation ends the solve cleanly (SNES's own
        # solve reuses this factor). In phase 1 the inertia is read: if H + λM is indefinite,
        # find (by ×10 search, then one geometric bisection) an extra shift just large
        # enough to make it definite: the step is then a descent direction for the line
        # search, and along an unstable mode it is long — too large a shift would only crawl
        # away from a saddle. The polish (phase 2) is plain Newton: it converges to the
        # nearby stationary point.
        ksp = snes.getKSP()
        ksp.setOperators(A, A)
        current = 0.0

        def negatives(extra: float) -> tuple[int, int, int] | None:
            nonlocal current
            self._add_shift(A, extra - current)
            current = extra
            try:
                factor = factorise(ksp)
            except FactorisationError:
                self._linear_failed = True
                return None
            return factor.getInertia()

        inertia = negatives(0.0)
        if inertia is None or self._phase != 1:
            return
        if inertia[0] > 0:
            self.negative_curvature_seen += 1
            diag_scale = A.getDiagonal().norm(PETSc.NormType.INFINITY) / max(
                self._mass.norm(PETSc.NormType.INFINITY), 1e-300
            )
            # warm start below the previous correction, so it can also shrink again
            lo, hi = 0.0, max(0.25 * self._last_correction, 1e-8 * diag_scale)
            # far past where H + λM is diagonally dominant a negative pivot cannot be H's:
            # the search ends and the solve fails cleanly instead of raising λ to infinity
            cap = 1e6 * diag_scale
            while (found := negatives(hi)) is None or found[0] > 0:
                if found is None or hi > cap:
                    self._linear_failed = True
                    self.shifts[-1] = shift + hi
                    return
                lo, hi = hi, 10.0 * hi
            for _ in range(1 if lo > 0 else 0):
                mid = np.sqrt(lo * hi)
                found = negatives(mid)
                if found is None:
                    return
                if found[0] > 0:
                    lo = mid
                else:
                    hi = mid
            inertia = negatives(hi)
            if inertia is None:
                return
            self._last_correction = hi
            shift += hi
        self.last_inertia = inertia
        self.shifts[-1] = shift

    def _add_shift(self, A: PETSc.Mat, shift: float) -> None:
        self._mass.copy(self._shift_vec)
        self._shift_vec.scale(shift)
        A.setDiagonal(self._shift_vec, addv=PETSc.InsertMode.ADD_VALUES)
        A.assemble()

    def _precheck(self, x, y) -> None:
        # SNES moves to x − λ y; shorten y so that J > 1 and the items stay valid
        y.copy(self._step.x.petsc_vec)
        self._step.x.petsc_vec.scale(-1.0)
        self._step.x.scatter_forward()
        alpha = 1.0
        if self.gdim == 2 and self._cells.size:
            F0 = self._gradu.eval(self._mesh, self._cells) + np.eye(2)
            G = self._gradw.eval(self._mesh, self._cells)
            alpha = _fraction_to_boundary(F0.reshape(-1, 2, 2), G.reshape(-1, 2, 2), self.tau)
            if self._nodes is not None:
                F0 = self._nodes[0].eval(self._mesh, self._cells) + np.eye(2)
                G = self._nodes[1].eval(self._mesh, self._cells)
                alpha = min(alpha, _fraction_to_boundary(
                    F0.reshape(-1, 2, 2), G.reshape(-1, 2, 2), self.tau, floor=0.0))
        for item in self.items:
            alpha = min(alpha, item.max_step(self.u, self._step))
        alpha = self.comm.allreduce(alpha, MPI.MIN)
        if alpha < 1.0:
            y.scale(alpha)

    def _phase1_converged(self, snes, it, norms):
        """Default absolute test, plus a hand-over to phase 2 once the energy of successive
        iterates changes by no more than its round-off (the energy line search is blind
        there)."""
        _, _, fnorm = norms
        Reason = PETSc.SNES.ConvergedReason
        if self._linear_failed:
            return Reason.DIVERGED_LINEAR_SOLVE
        if not np.isfinite(fnorm):
            return Reason.DIVERGED_FNORM_NAN
        if fnorm <= self.atol:
            return Reason.CONVERGED_FNORM_ABS
        self._set_state(snes.getSolution())
        energy = self.energy()
        history = self._energy_history
        history.append(energy)
        if len(history) > 1 and fnorm < self.polish_atol:
            noise = 1e3 * np.finfo(float).eps * max(abs(energy), 1.0)
            if history[-2] - energy <= noise:
                return Reason.CONVERGED_ITS
        if it >= self.max_it:
            return Reason.DIVERGED_MAX_IT
        return Reason.ITERATING

    def _make_snes(self, phase: int) -> PETSc.SNES:
        self._phase = phase
        snes = PETSc.SNES().create(self.comm)
        snes.setOptionsPrefix(f"{self.prefix}p{phase}_")
        snes.setType("newtonls")
        snes.getLineSearch().setType("bt")
        ksp = snes.getKSP()
        ksp.setType("preonly")
        ksp.getPC().setType("cholesky")
        ksp.getPC().setFactorSolverType("mumps")
        # MUMPS reads these whenever it (re)creates the factor, e.g. after the contact
        # pattern grew
        opts = PETSc.Options(snes.getOptionsPrefix())
        for key, value in mumps_controls(self.comm).items():
            opts[f"mat_mumps_icntl_{key}"] = value
        snes.setFromOptions()  # user overrides under the prefix still apply
        atol = self.atol
        snes.setTolerances(atol=atol, rtol=0.0, stol=0.0, max_it=self.max_it)
        snes.setFunction(self._function, self._b)
        snes.setJacobian(self._jacobian, self._A, self._A)
        self._linear_failed = False
        if phase == 1:
            snes.setObjective(self._objective)
            self._energy_history = []
            snes.setConvergenceTest(self._phase1_converged)
        snes.setLineSearchPreCheck(self._precheck)
        if self.monitor is not None:
            snes.setMonitor(lambda s, it, fn: self.monitor(phase, it, fn))
        return snes

    # -- driver -------------------------------------------------------------------------------
    def solve(self) -> SolveResult:
        """Minimise from the current ``u``; ``u`` holds the final iterate."""
        t0 = time.perf_counter()
        self.shifts = []
        self.negative_curvature_seen = 0
        self._last_correction = 0.0  # no state carried between solves: runs can resume
        self._A = self.create_matrix()
        self.u.x.petsc_vec.copy(self._x)
        self._set_state(self._x)
        if not self.admissible():
            raise DomainError(
                f"initial state outside the domain: min J = {self.min_J():.6g} (must be > 1), "
                f"or particles interpenetrate"
            )
        iters = [0, 0]
        reason = 0
        for phase in (1, 2):
            snes = self._make_snes(phase)
            snes.solve(None, self._x)
            reason = snes.getConvergedReason()
            iters[phase - 1] = snes.getIterationNumber()
            fnorm = snes.getFunctionNorm()
            snes.destroy()
            if phase == 1 and reason < 0 and not (
                reason == PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH
                and fnorm < self.polish_atol
            ):
                break  # a genuine failure: not merely round-off in the energy
            if phase == 1 and fnorm <= self.atol and reason > 0:
                break  # otherwise (CONVERGED_ITS, or a stalled line search): polish
        self._set_state(self._x)
        b = self.assemble_residual()
        rnorm = b.norm()
        mj = self.min_J()
        converged = reason > 0 and rnorm <= self.atol * (1 + 1e-12) and self.admissible()
        result = SolveResult(
            converged=bool(converged),
            reason=int(reason),
            iterations=sum(iters),
            residual_norm=float(rnorm),
            energy=self.energy(),
            min_J=mj,
            wall_s=time.perf_counter() - t0,
            negative_curvature=self.negative_curvature_seen,
            inertia=self.last_inertia,
            shifts=list(self.shifts),
            phase_iterations=(iters[0], iters[1]),
        )
        return result

    def lowest_mode(self, tol: float = 1e-8) -> tuple[float, PETSc.Vec]:
        """Lowest eigenpair of H v = λ M v at the current u (SLEPc, shift-and-invert).

        The shift σ is lowered until H − σM is positive definite (MUMPS inertia), so the
        eigenvalue nearest σ is the lowest one. Used to leave saddle points along the
        direction of steepest negative curvature.
        """
        from slepc4py import SLEPc

        H = self.assemble_hessian()
        scale = H.getDiagonal().norm(PETSc.NormType.INFINITY) / max(
            self._mass.norm(PETSc.NormType.INFINITY), 1e-300)
        sigma = -1e-8 * scale
        while self._negative_count(H, -sigma) > 0:
            sigma *= 10.0
        Mmat = H.duplicate()
        Mmat.zeroEntries()
        mass = self._mass.copy()
        with mass.localForm() as loc:  # Dirichlet dofs: unit mass keeps B definite
            loc.array[loc.array == 0.0] = 1.0
        Mmat.setDiagonal(mass)
        Mmat.assemble()
        eps = SLEPc.EPS().create(self.comm)
        eps.setOperators(H, Mmat)
        eps.setProblemType(SLEPc.EPS.ProblemType.GHEP)
        eps.setWhichEigenpairs(SLEPc.EPS.Which.TARGET_REAL)
        eps.setTarget(sigma)
        st = eps.getST()
        st.setType(SLEPc.ST.Type.SINVERT)
        ksp = st.getKSP()
        ksp.setType("preonly")
        ksp.getPC().setType("cholesky")
        ksp.getPC().setFactorSolverType("mumps")
        eps.setDimensions(1)
        eps.setTolerances(tol, 200)
        eps.solve()
        if eps.getConverged() < 1:
            raise RuntimeError("lowest eigenmode did not converge")
        v = H.createVecRight()
        value = eps.getEigenpair(0, v).real
        eps.destroy()
        Mmat.destroy()
        H.destroy()
        return float(value), v

    def _negative_count(self, H: PETSc.Mat, shift: float) -> int:
        A = H.duplicate(copy=True)
        if shift:
            self._add_shift(A, shift)
        negative = ldlt_inertia(A)[0]
        A.destroy()
        return negative

    def inertia(self, shift: float = 0.0) -> tuple[int, int, int]:
        """(negative, zero, positive) pivot counts of LDLᵀ of H + shift·M at the current u."""
        A = self.assemble_hessian()
        if shift > 0:
            self._add_shift(A, shift)
        result = ldlt_inertia(A)
        A.destroy()
        return result
