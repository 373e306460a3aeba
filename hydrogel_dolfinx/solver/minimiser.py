"""Energy minimisation with PETSc SNES: a UFL energy plus energy items (contact, domain, ...).

The total energy is ``E(u) = ∫ W dX + Σ_items E_item(u)``. SNES Newton solves ∇E = 0 with the
Jacobian ``H = ∇²E`` and these safeguards, which make it robust on packings:

* **Proximal (Levenberg–Marquardt) shift.** The linear system is ``(H + λ M) δ = −∇E`` with
  ``M`` the lumped (dry) mass matrix and ``λ = c ‖∇E‖ min(1, ‖∇E‖/g_ref)``. Free particles,
  rattlers and the global translation are zero modes of ``H``; far from equilibrium the
  shift bounds their step by ``~1/(c·area)``; it vanishes like ``‖∇E‖²`` at convergence, so
  the converged state is an exact stationary point and soft modes (a particle's rotation
  against frictionless facets) are not slowed down: the local rate stays quadratic.
* **Inertia control.** If the factorisation ``LDLᵀ`` shows negative pivots, the shift grows
  just enough to make the matrix positive definite (:func:`~.linalg.definite_shift`), so
  every step of the energy phase descends. ``correction="fresh"`` factorises the Hessian
  itself first at every iteration (two or more factorisations where it is indefinite);
  ``"carried"`` first adds the last iteration's correction shrunk by √10, so that an
  indefinite stretch of iterations (near jamming, most of them) costs about one
  factorisation each while the correction still suffices, and the correction fades within a
  few iterations once the Hessian is definite again.
* **Steps the items accept.** Before the line search the step is shortened to the smallest
  ``max_step`` of the items (the J > 1 domain: fraction to the boundary; contact: no pair may
  close by more than half); a trial state that an item finds inadmissible has energy +∞.
  Where the energy keeps falling across that edge (node pairs let a surface node press into
  another particle between two of its nodes), the iterates converge onto the edge with
  ‖∇E‖ finite. With ``PINNED_ITERATIONS`` set (off by default), once that many steps in a
  row are cut by an item, leave ‖∇E‖ unchanged (1 %) and gain at most ``PINNED_RATIO`` of
  the energy of the step before (the contact's step limit halves the gap each time), no
  equilibrium is near, and the solve fails (``SolveResult.pinned``) instead of spending its
  budget there.
* **The minimum along a cut step** (``cut_search="minimum"``; off by default). Where an item
  cut the step, the energy phase first moves to the energy's minimum along the cut step
  (:func:`~.linesearch.golden_minimum`, ``CUT_REDUCTIONS`` reductions) instead of letting
  the backtracking start at the cut end, next to a collision.
* **Energy line search, then polish.** Phase 1 backtracks on the energy change from the
  solve's start, integrated as one pointwise difference ``∫ W(F(u)) − W(F(u₀)) dX``: the
  energy itself (about 10⁵ NkT at 36 particles, mostly the mixing term of the swollen gel)
  has a round-off near 10⁻⁹, as large as the gain of a Newton step near jamming, where the
  line search would otherwise compare noise; the difference is exact to about 10⁻¹². It also carries
  soft modes (a particle leaving a contact) to their end. Once the energy decrease of a step
  drops below round-off, its line search stalls and phase 2 finishes without the energy:
  phase 2 takes plain Newton steps (no inertia correction) under a residual-norm line search,
  which converges to saddles too. ``polish="definite"`` first tries phase 3: phase 1's
  inertia-corrected step with the root of the directional derivative along it (PETSc's
  critical-point line search), which needs gradients only and still descends where the
  Hessian is indefinite (a stiff barrier near jamming); where its secant meets round-off
  (near atol) phase 2 finishes. Whether the point reached is a minimum is then
  checked by the caller with :meth:`Equilibrium.inertia`.

A solve is accepted only if SNES's converged reason is positive at the absolute residual
tolerance ``atol`` (ℓ² norm of the nodal force vector, in NkT × dry length) and every item
finds the final state admissible. Where ‖∇E‖ cannot get that low in double precision —
a stiff barrier at high pressure: round-off of one unit in the last place of the unknowns
moves the contact forces by about 1e-9 — the convergence tests accept ‖∇E‖ up to that
floor, measured at the iterate (:meth:`Equilibrium.residual_floor`), and never above
``FLOOR_WINDOW × atol``.

The Hessian matrix and its LDLᵀ analysis are kept from one solve to the next while no item's
couplings change (``pattern_version``), so a Newton iteration repeats only the numeric
factorisation.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import ufl
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

from hydrogel_dolfinx import jit
from hydrogel_dolfinx.solver import linalg
from hydrogel_dolfinx.solver.items import DomainError, EnergyItem, pattern_key, violations
from hydrogel_dolfinx.solver.items import admissible as items_admissible
from hydrogel_dolfinx.solver.linesearch import golden_minimum

__all__ = ["Equilibrium", "SolveResult"]

# a residual that is not finite (older petsc4py name the reason DIVERGED_FNORM_NAN)
_NOT_FINITE = getattr(PETSc.SNES.ConvergedReason, "DIVERGED_FUNCTION_NANORINF", None)
if _NOT_FINITE is None:
    _NOT_FINITE = PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN
# a solve pressed onto the edge of the admissible set (module docstring): the iterations
# that tell it (None: never stopped there — the default until whole ensembles have been
# compared with it on), how little ‖∇E‖ may change over them, the energy gain ratio
PINNED_ITERATIONS: int | None = None
# the round-off floor of ‖∇E‖ is measured only, and applies only, below this multiple of atol
FLOOR_WINDOW = 10.0
PINNED_CHANGE = 0.01
PINNED_RATIO = 0.75
# golden-section reductions of a cut step (cut_search="minimum"): its bracket to 0.056 of it
CUT_REDUCTIONS = 6


@dataclass
class SolveResult:
    converged: bool
    reason: int
    iterations: int
    residual_norm: float
    energy: float
    wall_s: float
    negative_curvature: int = 0  # Newton iterations that met negative curvature
    inertia: tuple[int, int, int] | None = None
    shifts: list[float] = field(default_factory=list)
    phase_iterations: tuple[int, int] = (0, 0)
    pinned: bool = False  # stopped on the edge of the admissible set (module docstring)
    residual_floor: float | None = None  # the round-off floor accepted instead of atol

    def raise_if_failed(self) -> SolveResult:
        if not self.converged:
            raise RuntimeError(
                f"equilibrium not reached: SNES reason {self.reason} after {self.iterations} "
                f"iterations, residual {self.residual_norm:.3e}"
            )
        return self


class Equilibrium:
    """Minimise ``energy_form + Σ items`` over ``u`` with PETSc SNES (module docstring).

    Args:
        u: displacement (initial guess; holds the result).
        energy_form: UFL energy form.
        bcs: Dirichlet conditions (u satisfies them on entry).
        items: non-UFL energy terms (:class:`~.items.EnergyItem`).
        atol: absolute tolerance on ‖∇E‖₂.
        polish_atol: phase 2 takes over only if the energy line search stalls (round-off)
            below this residual; a stall above it is a failure.
        shift_factor: c in λ = c ‖∇E‖ min(1, ‖∇E‖/g_ref) (0 disables the proximal shift).
        shift_reference: g_ref, the residual below which the shift decays quadratically.
        max_it: Newton iterations per phase.
        roundoff: ``"resolved"`` (the energy change and the residual's round-off floor, module
            docstring) or ``"plain"`` (the total energy, ``atol`` alone: as before they were).
        prefix: PETSc options prefix for user overrides (``-<prefix>p1_snes_...``).
        monitor: ``monitor(phase, iteration, ‖∇E‖)`` after every iteration.
    """

    def __init__(self, u: fem.Function, energy_form: ufl.Form, *,
                 bcs: Sequence[fem.DirichletBC] = (), items: Sequence[EnergyItem] = (),
                 atol: float = 1e-9, polish_atol: float = 1e-5, shift_factor: float = 1.0,
                 shift_reference: float = 1.0, max_it: int = 100, prefix: str = "hydrogel_",
                 polish: str = "plain", correction: str = "fresh", roundoff: str = "resolved",
                 cut_search: str = "backtrack", monitor=None):
        if atol <= 0:
            raise ValueError(f"atol must be > 0, got {atol}")
        if polish not in ("plain", "definite"):
            raise ValueError(f"polish must be 'plain' or 'definite', got {polish!r}")
        if correction not in ("fresh", "carried"):
            raise ValueError(f"correction must be 'fresh' or 'carried', got {correction!r}")
        if roundoff not in ("resolved", "plain"):
            raise ValueError(f"roundoff must be 'resolved' or 'plain', got {roundoff!r}")
        if cut_search not in ("backtrack", "minimum"):
            raise ValueError("cut_search must be 'backtrack' or 'minimum', got "
                             f"{cut_search!r}")
        self.cut_search = cut_search
        self.roundoff = roundoff
        self.polish = polish
        self.correction = correction
        self.u = u
        self.bcs = list(bcs)
        self.items = list(items)
        self.atol = atol
        self.polish_atol = max(polish_atol, atol)
        self.shift_factor = shift_factor
        self.shift_reference = shift_reference
        self.max_it = max_it
        self.prefix = prefix
        self.monitor = monitor
        V = u.function_space
        self.comm = V.mesh.comm
        self.comms = (self.comm, V.dofmap.index_map.comm)  # of its matrices, of its vectors
        v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
        residual = ufl.derivative(energy_form, u, v)
        self._E = jit.form(energy_form)
        # the line search's energy: the change from the start of the solve (module docstring)
        self._u_start = fem.Function(V)
        self._E_change = jit.form(energy_form - ufl.replace(energy_form, {u: self._u_start}))
        self._E_start = 0.0  # E at the start, whose size sets the hand-over's round-off
        self._F = jit.form(residual)
        self._J = jit.form(ufl.derivative(residual, u, du))
        self.mass = self._lumped_mass(V, v)
        self._shift_work = self.mass.duplicate()
        self._step = fem.Function(V)
        self._b = fem_petsc.create_vector(V)
        self._floor_b = fem_petsc.create_vector(V)
        self._floor: float | None = None  # the floor accepted by the last convergence test
        self._first_fnorm = np.inf  # ‖∇E‖ at the start of a polish (its divergence test)
        self._x = u.x.petsc_vec.copy()
        self._A: PETSc.Mat | None = None
        self._pattern = None
        self.linear = linalg.DirectSolver(self.comm)
        self.state_linear = linalg.DirectSolver(self.comm)  # H at a state, for its users
        self._state = None  # (state key, shift, matrix) of the last state_factor
        self._state_pattern = None
        self.version = 0  # counts the states u has held (every refresh)
        self._seen: np.ndarray | None = None  # this rank's u at the items' last update
        self._snes_of: dict[int, PETSc.SNES] = {}
        self.shifts: list[float] = []
        self.negative_curvature_seen = 0  # Jacobians that needed the inertia fix (phases 1, 3)
        self.cut_minima = 0  # cut steps shortened to their energy minimum (cut_search)
        self._last_correction = 0.0
        self._linear_failed = False
        self._phase = 1
        self._energy_history: list[float] = []
        self._last_fnorm = np.inf  # ‖∇E‖ at the iteration before
        self._cut = False  # the last step was shortened by an item's max_step
        self._pinned = 0  # consecutive iterations pressed onto the edge
        self.pinned = False
        self.last_inertia: tuple[int, int, int] | None = None

    def _lumped_mass(self, V, v) -> PETSc.Vec:
        """Lumped dry mass: the metric of the proximal shift, zero on Dirichlet dofs."""
        ones = ufl.as_vector([1.0] * V.mesh.geometry.dim)
        mass = fem_petsc.assemble_vector(jit.form(ufl.inner(ones, v) * ufl.dx))
        mass.ghostUpdate(PETSc.InsertMode.ADD, PETSc.ScatterMode.REVERSE)
        fem_petsc.set_bc(mass, self.bcs, alpha=0.0)
        return mass

    # -- state and evaluation ---------------------------------------------------------------
    def _set_state(self, x: PETSc.Vec) -> None:
        x.copy(self.u.x.petsc_vec)
        self.u.x.scatter_forward()
        # SNES asks for the objective, residual and Hessian of one point in turn (about 5 in
        # 6 calls in a barrier run): the items are there already if they last saw this u
        seen = self._seen is not None and np.array_equal(x.getArray(readonly=True), self._seen)
        if not self.comm.allreduce(seen, MPI.LAND):
            self.refresh()

    def refresh(self) -> None:
        """Tell the items that ``u`` changed (call after editing ``u`` by hand)."""
        self.version += 1
        for item in self.items:
            item.update(self.u)
        self._seen = self.u.x.petsc_vec.getArray(readonly=True).copy()

    def admissible(self) -> bool:
        """Every item's condition holds at the current ``u`` (same answer on every rank)."""
        return items_admissible(self.items)

    def _with_items(self, form: fem.Form) -> float:
        """The scalar ``form`` plus every item's energy at the current ``u``; +inf outside
        the model (an item's state not admissible) or where it is not finite."""
        if not self.admissible():
            return np.inf
        e = self.comm.allreduce(fem.assemble_scalar(form), MPI.SUM)
        e += sum(item.energy() for item in self.items)
        return float(e) if np.isfinite(e) else np.inf

    def energy(self) -> float:
        """Total energy at the current ``u``; +inf outside the model or where not finite."""
        return self._with_items(self._E)

    def energy_change(self) -> float:
        """E(u) − E(u₀), u₀ the start of the current solve, with the round-off of the change
        (module docstring): +inf where :meth:`energy` is."""
        return self._with_items(self._E_change)

    def _search_energy(self) -> float:
        """The energy phase's objective: the change (resolved) or the total (plain)."""
        return self.energy_change() if self.roundoff == "resolved" else self.energy()

    def residual_floor(self) -> float:
        """‖∇E(u + p) − ∇E(u)‖ with ``p`` one unit in the last place of every unknown, of
        random sign: the change that round-off in the unknowns alone makes to the residual
        (ℓ², global). No Newton step can bring ‖∇E‖ reliably below it. ``u`` is restored."""
        u0 = self.u.x.array.copy()
        dofmap = self.u.function_space.dofmap
        n = dofmap.index_map.size_local * dofmap.index_map_bs
        b0 = self.assemble_residual(self._floor_b).copy()
        signs = np.random.default_rng(1 + self.comm.rank).choice([-1.0, 1.0], n)
        self.u.x.array[:n] = u0[:n] + np.spacing(np.abs(u0[:n])) * signs
        self.u.x.scatter_forward()
        self.refresh()
        try:
            b1 = self.assemble_residual(self._floor_b)
            b1.axpy(-1.0, b0)
            return float(b1.norm())
        finally:
            b0.destroy()
            self.u.x.array[:] = u0
            self.refresh()

    def _attained(self, fnorm: float) -> bool:
        """‖∇E‖ at ``atol``, or within FLOOR_WINDOW of it and at the round-off floor of the
        current iterate (module docstring); the floor used is kept for the result."""
        if fnorm <= self.atol:
            return True
        if self.roundoff == "plain" or fnorm > FLOOR_WINDOW * self.atol:
            return False
        floor = self.residual_floor()
        if fnorm <= floor:
            self._floor = floor
            return True
        return False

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
        from dolfinx.cpp.la.petsc import create_matrix

        A = create_matrix(self.comm, pattern)
        if self.comm.size > 1:  # couplings the pattern cannot hold: those across ranks
            remote = [item.remote_couplings() for item in self.items
                      if hasattr(item, "remote_couplings")]
            rows = np.concatenate([np.zeros(0, np.int64), *(r for r, _ in remote)])
            cols = np.concatenate([np.zeros(0, np.int64), *(c for _, c in remote)])
            template, A = A, linalg.preallocated_matrix(A, pattern, rows, cols)
            template.destroy()
        # a coupling no item announced is still allocated by PETSc (a new pattern: the next
        # factorisation redoes its analysis)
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

    def add_mass_shift(self, A: PETSc.Mat, shift: float) -> None:
        """A ← A + shift · M (M the lumped mass)."""
        linalg.add_scaled_diagonal(A, self.mass, shift, self._shift_work)

    def proximal_shift(self, fnorm: float) -> float:
        """The proximal shift λ of the Newton system at ‖∇E‖ = ``fnorm`` (module
        docstring)."""
        shift = self.shift_factor * fnorm * min(1.0, fnorm / self.shift_reference)
        # the floor lifts the numerically zero rigid modes (rattlers, global translation),
        # so that round-off in them is not taken for negative curvature
        return max(shift, linalg.ZERO_MODE_SHIFT)

    # -- SNES callbacks -----------------------------------------------------------------------
    def _objective(self, snes, x) -> float:
        self._set_state(x)
        return self._search_energy()

    def _function(self, snes, x, b) -> None:
        self._set_state(x)
        self.assemble_residual(b)

    def _jacobian(self, snes, x, A, P) -> None:
        self._set_state(x)
        if pattern_key(self.items) != self._pattern:
            # an item's couplings changed within this solve (a neighbour list rebuilt): a
            # matrix of the new pattern, for inserting them into the old one reallocates
            # row by row (0.4–0.9 s per change at 36 particles)
            A = self._matrix()
            snes.setJacobian(self._jacobian, A, A)
        self.assemble_hessian(A)
        shift = self.proximal_shift(snes.getFunctionNorm())
        carried = self.correction == "carried" and self._phase != 2
        # the last correction, shrunk, tried first (module docstring)
        kept = self._last_correction / np.sqrt(10.0) if carried else 0.0
        self.add_mass_shift(A, shift + kept)
        self.shifts.append(shift + kept)
        # factorise here, so that a failed factorisation ends the solve cleanly (SNES's own
        # solve reuses this factor); phase 1 also makes the matrix definite
        try:
            self.linear.factorise(A)
        except linalg.FactorisationError:
            self._linear_failed = True
            return
        if self._phase == 2:  # the plain polish: Newton's own step, saddles allowed
            return
        if self.linear.inertia()[0] > 0:
            self.negative_curvature_seen += 1
            # the search starts near the last correction: its first trial is that
            # correction /√10 (fresh) or, added to the shrunk one, the whole of it (carried)
            hint = 10.0 * kept if carried else self._last_correction
            extra = linalg.definite_shift(self.linear, A, self.mass, hint)
            if extra is None:
                self._linear_failed = True
                return
            self._last_correction = kept + extra
            shift += kept + extra
        elif carried:
            self._last_correction = kept
            shift += kept
        self.last_inertia = self.linear.inertia()
        self.shifts[-1] = shift

    def _precheck(self, x, y) -> None:
        # SNES moves to x − λ y; shorten y to what every item accepts
        y.copy(self._step.x.petsc_vec)
        self._step.x.petsc_vec.scale(-1.0)
        self._step.x.scatter_forward()
        alpha = 1.0
        for item in self.items:
            alpha = min(alpha, item.max_step(self.u, self._step))
        alpha = self.comm.allreduce(alpha, MPI.MIN)
        self._cut = alpha < 1.0
        if alpha < 1.0:
            y.scale(alpha)
            if self.cut_search == "minimum" and self._phase == 1:
                self._to_cut_minimum(x, y)

    def ray_energy(self, x: PETSc.Vec, y: PETSc.Vec):
        """``(energy, done)``: ``energy(t)`` is the line search's objective at ``x − t y``
        (+inf outside the model; it leaves ``u`` there); ``done()`` restores ``u`` to ``x``
        and frees the work vector."""
        trial = x.copy()

        def energy(t: float) -> float:
            x.copy(trial)
            trial.axpy(-t, y)
            self._set_state(trial)
            return self._search_energy()

        def done() -> None:
            self._set_state(x)
            trial.destroy()

        return energy, done

    def _to_cut_minimum(self, x: PETSc.Vec, y: PETSc.Vec) -> None:
        """Shorten the cut step ``y`` to the energy's minimum along it (module docstring),
        where that lies below the energy at ``x``; the line search then starts there."""
        energy, done = self.ray_energy(x, y)
        try:
            start = energy(0.0)
            t, best = golden_minimum(energy, CUT_REDUCTIONS)
        finally:
            done()
        if t < 1.0 and best < start:
            y.scale(t)
            self.cut_minima += 1

    def _phase1_converged(self, snes, it, norms):
        """Default absolute test, plus a hand-over to phase 2 once the energy of successive
        iterates changes by no more than its round-off (the energy line search is blind
        there)."""
        _, _, fnorm = norms
        Reason = PETSc.SNES.ConvergedReason
        if self._linear_failed:
            return Reason.DIVERGED_LINEAR_SOLVE
        if not np.isfinite(fnorm):
            return _NOT_FINITE
        self._set_state(snes.getSolution())
        if self._attained(fnorm):
            return Reason.CONVERGED_FNORM_ABS
        energy = self._search_energy()
        history = self._energy_history
        history.append(energy)
        if len(history) > 1 and fnorm < self.polish_atol:
            # the hand-over stays where the energy itself would go blind: below it the
            # polish converges quadratically anyway
            total = self._E_start if self.roundoff == "resolved" else energy
            noise = 1e3 * np.finfo(float).eps * max(abs(total), 1.0)
            if history[-2] - energy <= noise:
                return Reason.CONVERGED_ITS
        if self._pressed_onto_edge(fnorm):
            self.pinned = True
            return Reason.DIVERGED_LINE_SEARCH
        if it >= self.max_it:
            return Reason.DIVERGED_MAX_IT
        return Reason.ITERATING

    def _polish_converged(self, snes, it, norms):
        """The polishes' test: SNES's default one as set here (atol, max_it, the divergence
        tolerance; rtol and stol are off) with the round-off floor of :meth:`_attained`."""
        _, _, fnorm = norms
        Reason = PETSc.SNES.ConvergedReason
        if it == 0:
            self._first_fnorm = fnorm
        if self._linear_failed:
            return Reason.DIVERGED_LINEAR_SOLVE
        if not np.isfinite(fnorm):
            return _NOT_FINITE
        self._set_state(snes.getSolution())
        if self._attained(fnorm):
            return Reason.CONVERGED_FNORM_ABS
        if it >= self.max_it:
            return Reason.DIVERGED_MAX_IT
        if fnorm > snes.getDivergenceTolerance() * self._first_fnorm > 0:
            return Reason.DIVERGED_DTOL
        return Reason.ITERATING

    def _pressed_onto_edge(self, fnorm: float) -> bool:
        """The iterates converge onto the edge of the admissible set, not to a stationary
        point: PINNED_ITERATIONS cut steps in a row, each leaving ‖∇E‖ within PINNED_CHANGE
        and gaining at most PINNED_RATIO of the energy of the one before."""
        last, self._last_fnorm = self._last_fnorm, fnorm
        if PINNED_ITERATIONS is None:
            return False
        history = self._energy_history
        shrinking = (len(history) > 2 and history[-2] - history[-1]
                     <= PINNED_RATIO * (history[-3] - history[-2]))
        flat = abs(fnorm - last) <= PINNED_CHANGE * fnorm
        pressed = self._cut and flat and shrinking and fnorm > self.polish_atol
        self._pinned = self._pinned + 1 if pressed else 0
        return self._pinned >= PINNED_ITERATIONS

    def _snes(self, phase: int) -> PETSc.SNES:
        """The SNES of ``phase``, made once: destroying a SNES would reset the shared KSP
        and with it the kept LDLᵀ analysis."""
        self._phase = phase
        snes = self._snes_of.get(phase)
        if snes is None:
            snes = PETSc.SNES().create(self.comm)
            snes.setKSP(self.linear.ksp)  # one LDLᵀ for every phase
            snes.setOptionsPrefix(f"{self.prefix}p{phase}_")
            snes.setType("newtonls")
            # the polishes have no usable energy: the definite one (3) roots the slope along
            # the step, the plain one (2) backtracks on the residual norm
            snes.getLineSearch().setType("cp" if phase == 3 else "bt")
            snes.setFromOptions()  # user overrides under the prefix apply
            snes.setFunction(self._function, self._b)
            if phase == 1:
                snes.setObjective(self._objective)
                snes.setConvergenceTest(self._phase1_converged)
            else:
                snes.setConvergenceTest(self._polish_converged)
            snes.setLineSearchPreCheck(self._precheck)
            if self.monitor is not None:
                snes.setMonitor(lambda s, it, fn: self.monitor(phase, it, fn))
            self._snes_of[phase] = snes
        snes.setTolerances(atol=self.atol, rtol=0.0, stol=0.0, max_it=self.max_it)
        snes.setJacobian(self._jacobian, self._A, self._A)
        self._linear_failed = False
        self._energy_history = []
        self._last_fnorm, self._cut, self._pinned = np.inf, False, 0
        return snes

    def close(self) -> None:
        """Free the PETSc objects (the solver is unusable afterwards)."""
        for snes in self._snes_of.values():
            snes.destroy()
        self._snes_of.clear()
        self.linear.destroy()
        self.state_linear.destroy()
        self._floor_b.destroy()
        if self._state is not None:
            self._state[2].destroy()
            self._state = None
        if self._A is not None:
            self._A.destroy()
            self._A = None

    # -- driver -------------------------------------------------------------------------------
    def _matrix(self) -> PETSc.Mat:
        """The Hessian matrix, new only when some item's couplings changed."""
        key = pattern_key(self.items)
        if self._A is None or key != self._pattern:
            if self._A is not None:
                self._A.destroy()
            self._A, self._pattern = self.create_matrix(), key
        return self._A

    def _phases(self) -> tuple[int, list[int]]:
        """(reason, [energy-phase iterations, polish iterations])."""
        iters = [0, 0]
        reason = 0
        for phase in (1, 3, 2) if self.polish == "definite" else (1, 2):
            snes = self._snes(phase)
            snes.solve(None, self._x)
            reason = snes.getConvergedReason()
            iters[min(phase, 2) - 1] += snes.getIterationNumber()
            fnorm = snes.getFunctionNorm()
            if phase == 1 and reason < 0 and not (
                reason == PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH
                and fnorm < self.polish_atol
            ):
                break  # a genuine failure: not merely round-off in the energy
            if reason > 0 and (fnorm <= self.atol or self._floor is not None):
                break  # otherwise (CONVERGED_ITS, or a stalled line search): polish
        return reason, iters

    def solve(self) -> SolveResult:
        """Minimise from the current ``u``; ``u`` holds the final iterate."""
        t0 = time.perf_counter()
        self.shifts = []
        self.pinned = False
        self._floor = None
        self.negative_curvature_seen = 0
        self._last_correction = 0.0  # no state carried between solves: runs can resume
        self.u.x.petsc_vec.copy(self._x)
        self._set_state(self._x)
        if not self.admissible():
            raise DomainError(f"initial state outside the model: {violations(self.items)}")
        self.u.x.petsc_vec.copy(self._u_start.x.petsc_vec)
        self._u_start.x.scatter_forward()
        self._E_start = self.energy()
        self._matrix()
        reason, iters = self._phases()
        self._set_state(self._x)
        rnorm = self.assemble_residual().norm()
        bound = max(self.atol, self._floor or 0.0)
        converged = reason > 0 and rnorm <= bound * (1 + 1e-12) and self.admissible()
        linalg.release_garbage(*self.comms)  # the matrices and wrappers this solve dropped
        return SolveResult(
            converged=bool(converged),
            reason=int(reason),
            iterations=sum(iters),
            residual_norm=float(rnorm),
            energy=self.energy(),
            wall_s=time.perf_counter() - t0,
            negative_curvature=self.negative_curvature_seen,
            inertia=self.last_inertia,
            shifts=list(self.shifts),
            phase_iterations=(iters[0], iters[1]),
            pinned=self.pinned,
            residual_floor=self._floor,
        )

    # -- stability of the current state --------------------------------------------------------
    def state_factor(self, shift: float = linalg.ZERO_MODE_SHIFT) -> linalg.DirectSolver:
        """The LDLᵀ of H + shift·M at the current u, made once per state: the inertia check,
        the linear-response μ and the tangent predictor of one state share it. It holds that
        state until the next call at another state (keep it to solve after moving u)."""
        key = (self._state_key(), shift)
        cached = self._state is not None and self._state[:2] == key
        if self.comm.allreduce(cached, MPI.LAND):
            return self.state_linear
        A = self._state[2] if self._state is not None else None
        if A is None or self._state_pattern != pattern_key(self.items):
            if A is not None:
                A.destroy()
            A, self._state_pattern = self.create_matrix(), pattern_key(self.items)
        self.assemble_hessian(A)
        if shift > 0:
            self.add_mass_shift(A, shift)
        self._state = (*key, A)
        self.state_linear.factorise(A)
        return self.state_linear

    def _state_key(self) -> tuple:
        """What the Hessian depends on: u (this rank's entries), the items' own state (e.g.
        the periodic cell), so a state left and restored is recognised, and their couplings
        (a rebuilt pair list assembles the same Hessian in another order, other round-off)."""
        digest = hashlib.blake2b(self.u.x.array.tobytes(), digest_size=16).digest()
        return (digest, *(getattr(item, "state_token", lambda: None)() for item in self.items),
                pattern_key(self.items))

    def inertia(self, shift: float = 0.0) -> tuple[int, int, int]:
        """(negative, zero, positive) pivot counts of LDLᵀ of H + shift·M at the current u."""
        return self.state_factor(shift).inertia()

    def lowest_mode(self, tol: float = 1e-8) -> tuple[float, PETSc.Vec]:
        """Lowest eigenpair of H v = λ M v at the current u (:func:`~.linalg.lowest_eigenpair`):
        the direction of steepest negative curvature, to leave a saddle along."""
        H = self.assemble_hessian()
        try:
            return linalg.lowest_eigenpair(H, self.mass, tol)
        finally:
            H.destroy()
