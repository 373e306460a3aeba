"""Flory–Rehner equilibrium with SNES: free swelling, Taylor tests, domain errors."""

import gmsh
import numpy as np
import pytest
import ufl
from dolfinx import fem
from dolfinx.io import gmsh as gmshio
from helpers import (
    difference_bound,
    gathered,
    lowest_eigenvalue_without,
    remove_modes,
    rigid_modes,
    serial_hessian,
    taylor_rates,
)
from mpi4py import MPI
from petsc4py import PETSc
from scipy.spatial import cKDTree

from hydrogel_dolfinx.analysis.measure import StateProbe
from hydrogel_dolfinx.block import distorted_unit_square
from hydrogel_dolfinx.material import deformation_gradient, flory_rehner_energy
from hydrogel_dolfinx.monolith import free_swelling_ratio
from hydrogel_dolfinx.solver.domain import JacobianDomain
from hydrogel_dolfinx.solver.items import DomainError
from hydrogel_dolfinx.solver.minimiser import Equilibrium


def disk_mesh(comm, radius=1.0, h=0.1, center=(0.3, -0.2)):
    gmsh.initialize()
    gmsh.option.setNumber("General.Terminal", 0)
    if comm.rank == 0:
        tag = gmsh.model.occ.addDisk(*center, 0.0, radius, radius)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(2, [tag], 1)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.model.mesh.generate(2)
    mesh = gmshio.model_to_mesh(gmsh.model, comm, 0, gdim=2).mesh
    gmsh.finalize()
    return mesh


def _energy(u, n_omega, chi=0.0):
    return flory_rehner_energy(deformation_gradient(u), n_omega, chi) * ufl.dx


def _swelling_disk(comm, n_omega):
    """A dry disk meshed by Gmsh, and its Equilibrium started 2 % stretched about a point off
    the centre (J = 1 exactly is the singular dry state)."""
    mesh = disk_mesh(comm)
    V = fem.functionspace(mesh, ("Lagrange", 1, (2,)))
    u = fem.Function(V)
    u.interpolate(lambda x: 0.01 * np.vstack([x[0] - 2.0, x[1] + 1.0]))
    return u, Equilibrium(u, _energy(u, n_omega), items=[JacobianDomain(u)])


def _mass_weighted_mean(eq, u) -> np.ndarray:
    n = u.function_space.dofmap.index_map.size_local
    m = eq.mass.array.reshape(-1, 2)[:, 0]
    num = eq.comm.allreduce((m[:, None] * u.x.array.reshape(-1, 2)[:n]).sum(axis=0), MPI.SUM)
    return num / eq.comm.allreduce(m.sum(), MPI.SUM)


@pytest.mark.parallel
@pytest.mark.parametrize("n_omega", [1 / 20, 1 / 754])
def test_free_disk_swells_to_J0_from_dry_mesh(n_omega):
    comm = MPI.COMM_WORLD
    u, eq = _swelling_disk(comm, n_omega)
    mean0 = _mass_weighted_mean(eq, u)
    result = eq.solve()
    assert result.converged and result.reason > 0
    j0 = free_swelling_ratio(n_omega)
    m = StateProbe(u, n_omega, 0.0, j0).measurement()
    assert abs(m.mean_J - j0) < 1e-6 * j0
    assert abs(m.pressure) < 1e-8
    # the translations t are zero modes of H and of the residual of a free body, and the
    # proximal shift uses the same lumped mass M: every step δ has tᵀMδ = −tᵀg/λ = 0, so the
    # M-weighted mean displacement never moves (no flinging of the body) but by the round-off
    # of the direct solves: ε_mach κ ‖δ‖ per iteration, κ = λ_max/λ_min ≈ 360 here and ‖δ‖ ≤ 1,
    # i.e. ≤ 1e-12 for each of the ≤ 30 iterations
    drift = _mass_weighted_mean(eq, u) - mean0
    assert result.iterations <= 30 and np.abs(drift).max() < 3e-11
    # a minimum: no negative eigenvalue beyond the rigid modes (tiny shift lifts those)
    negative, _, _ = eq.inertia(shift=1e-8)
    assert negative == 0


@pytest.mark.parametrize("polish", ["plain", "definite"])
@pytest.mark.parametrize("roundoff", ["resolved", "plain"])
def test_either_polish_finishes_at_the_same_free_swelling(polish, roundoff):
    # a polish tolerance this loose hands the solve to the polish once the energy steps are
    # within round-off, so the polish itself must reach atol, at the state phase 1 would
    comm = MPI.COMM_WORLD
    n_omega = 1 / 20
    u, _ = _swelling_disk(comm, n_omega)
    eq = Equilibrium(u, _energy(u, n_omega), items=[JacobianDomain(u)], polish=polish,
                     polish_atol=1e-2, roundoff=roundoff)
    result = eq.solve()
    assert result.converged and result.phase_iterations[1] >= 1
    j0 = free_swelling_ratio(n_omega)
    assert abs(StateProbe(u, n_omega, 0.0, j0).measurement().mean_J - j0) < 1e-6 * j0
    with pytest.raises(ValueError, match="polish"):
        Equilibrium(u, _energy(u, n_omega), polish="hard")
    with pytest.raises(ValueError, match="roundoff"):
        Equilibrium(u, _energy(u, n_omega), roundoff="exact")


def test_a_carried_correction_reaches_the_same_swelling_with_fewer_searches():
    # swelling from the nearly dry (singular) state crosses indefinite Hessians for many
    # iterations: fresh searches a shift at each of them; carried reuses the shrunk last one
    # and searches only where that no longer suffices — same minimum, to the solver's
    # tolerance (mean J to 1e-6 relative, as the free-swelling test)
    comm = MPI.COMM_WORLD
    n_omega = 1 / 20
    j0 = free_swelling_ratio(n_omega)
    searches = {}
    for correction in ("fresh", "carried"):
        u, _ = _swelling_disk(comm, n_omega)
        eq = Equilibrium(u, _energy(u, n_omega), items=[JacobianDomain(u)],
                         correction=correction)
        result = eq.solve()
        assert result.converged and eq.inertia(shift=1e-8)[0] == 0
        assert abs(StateProbe(u, n_omega, 0.0, j0).measurement().mean_J - j0) < 1e-6 * j0
        searches[correction] = result.negative_curvature
    assert searches["fresh"] >= 3 and 1 <= searches["carried"] < searches["fresh"]
    with pytest.raises(ValueError, match="correction"):
        Equilibrium(u, _energy(u, n_omega), correction="lazy")


def _taylor_remainders(f0, f1, h_values):
    return np.array([np.linalg.norm(np.atleast_1d(f1(h) - f0(h))) for h in h_values])


@pytest.mark.parallel
def test_taylor_residual_and_jacobian_on_distorted_mesh():
    comm = MPI.COMM_WORLD
    mesh = distorted_unit_square(comm, 5, amplitude=0.3)
    V = fem.functionspace(mesh, ("Lagrange", 2, (2,)))
    u = fem.Function(V)
    u.interpolate(lambda x: np.vstack([0.8 * x[0] + 0.1 * np.sin(3 * x[1]), 0.9 * x[1]]))
    n_omega = fem.Constant(mesh, 1 / 20)  # constant and chi: the per-cell path is tested below
    eq = Equilibrium(u, _energy(u, n_omega, 0.2), items=[JacobianDomain(u)])
    rng = np.random.default_rng(3 + comm.rank)
    du = fem.Function(V)
    du.x.array[:] = rng.uniform(-1, 1, du.x.array.size) * 0.05
    du.x.scatter_forward()
    u0 = u.x.array.copy()

    def at(h):
        u.x.array[:] = u0 + h * du.x.array
        eq.refresh()

    for rates in taylor_rates(eq, at, du.x.petsc_vec, 0.1 * 0.5 ** np.arange(5)):
        assert np.all(rates > 1.9), rates  # second-order remainder


def test_cellwise_parameters_taylor_and_values():
    from dolfinx import mesh as dmesh

    from hydrogel_dolfinx.material import cellwise_parameters

    comm = MPI.COMM_WORLD
    msh = distorted_unit_square(comm, 4)
    tdim = msh.topology.dim
    cells = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
    mid = dmesh.compute_midpoints(msh, tdim, cells)
    tags = np.where(mid[:, 0] < 0.5, 1, 2).astype(np.int32)
    ct = dmesh.meshtags(msh, tdim, cells, tags)
    n_omega, chi = cellwise_parameters(msh, ct, {1: (1 / 20, 0.0), 2: (1 / 754, 0.5)})
    assert set(np.unique(n_omega.x.array)) == {1 / 20, 1 / 754}
    with pytest.raises(ValueError, match="n_omega"):
        cellwise_parameters(msh, ct, {1: (0.0, 0.0), 2: (1 / 754, 0.0)})
    with pytest.raises(ValueError, match="missing"):
        cellwise_parameters(msh, ct, {1: (1 / 20, 0.0)})


def test_domain_error_instead_of_nan():
    comm = MPI.COMM_WORLD
    mesh = distorted_unit_square(comm, 4)
    V = fem.functionspace(mesh, ("Lagrange", 1, (2,)))
    u = fem.Function(V)
    u.interpolate(lambda x: np.vstack([-0.2 * x[0], 0.0 * x[1]]))  # J = 0.8 < 1
    probe = StateProbe(u, 1 / 20, 0.0, free_swelling_ratio(1 / 20))
    with pytest.raises(DomainError, match="J"):
        probe.measurement()
    eq = Equilibrium(u, _energy(u, 1 / 20), items=[JacobianDomain(u)])
    assert eq.energy() == np.inf
    with pytest.raises(DomainError, match="min J"):
        eq.solve()
    u.interpolate(lambda x: np.vstack([-2.0 * x[0], 1.0 * x[1]]))  # inverted: J < 0
    with pytest.raises(DomainError):
        probe.measurement()


@pytest.mark.parallel
def test_step_never_leaves_domain_near_dry_limit():
    """Block compressed to J ≈ 1.02 with the interior far off: the fraction-to-boundary rule
    must keep every iterate at J > 1 and still converge."""
    from hydrogel_dolfinx.block import solve_block

    n_omega = 1 / 20
    phi = free_swelling_ratio(n_omega) / 1.02
    m, result = solve_block(n_omega, phi, n=4)
    assert result.converged and m.min_J > 1.0
    assert np.isfinite(m.pressure) and m.pressure > 10.0


@pytest.mark.parallel
def test_stretch_ratio_of_homogeneous_deformations():
    # F = R(θ) diag(a, b) on a distorted mesh: the ratio is a/b in every cell, whatever the
    # rotation; an isotropic F gives exactly 1
    comm = MPI.COMM_WORLD
    mesh = distorted_unit_square(comm, 4)
    V = fem.functionspace(mesh, ("Lagrange", 1, (2,)))
    u = fem.Function(V)
    j0 = free_swelling_ratio(1 / 20)
    for F, expected in [(np.diag([1.6, 1.6]), 1.0), (np.diag([2.4, 1.5]), 1.6)]:
        c, s = np.cos(0.3), np.sin(0.3)
        G = np.array([[c, -s], [s, c]]) @ F - np.eye(2)
        u.interpolate(lambda x, G=G: G @ x[:2])
        m = StateProbe(u, 1 / 20, 0.0, j0).measurement()
        assert m.max_stretch_ratio == pytest.approx(expected, rel=1e-12)


def test_inertia_search_ends_when_no_shift_removes_the_negative_pivot(monkeypatch):
    # a concave term gives H a negative direction; with the shift disabled no λ can remove
    # it, as when a factorisation reports a pivot that is not H's: the search must stop at
    # its cap and the solve fail cleanly (reason < 0), not raise λ forever
    mesh = distorted_unit_square(MPI.COMM_SELF, 3)
    V = fem.functionspace(mesh, ("Lagrange", 1, (2,)))
    u = fem.Function(V)
    stretch = np.sqrt(free_swelling_ratio(1 / 20))
    u.interpolate(lambda x: (stretch - 1.0) * x[:2])
    energy = _energy(u, 1 / 20) - 1e3 * ufl.inner(u, u) * ufl.dx
    eq = Equilibrium(u, energy, items=[JacobianDomain(u)], max_it=5)
    from hydrogel_dolfinx.solver import linalg

    monkeypatch.setattr(linalg, "add_scaled_diagonal", lambda A, d, s, work=None: A.assemble())
    result = eq.solve()
    assert not result.converged and result.reason < 0
    assert result.iterations <= 1


@pytest.mark.parallel
def test_equilibrium_recovers_from_a_factorisation_out_of_work_space():
    # a starved MUMPS work space once left the inertia search reading stale pivot counts
    # (a hang) and the linear-response μ a solution of inf: the solve must instead rebuild
    # the factor and reach the same state as an unstarved solve
    comm = MPI.COMM_WORLD
    states, residuals = [], []
    for starve in (False, True):
        u, eq = _swelling_disk(comm, 1 / 20)
        if starve:  # this solver's own MUMPS controls: 5 % of the estimated work space
            eq.linear.controls[14] = -95
        result = eq.solve()
        assert result.converged and result.reason > 0
        assert (eq.linear.retries > 0) == starve
        X, values = gathered(u.function_space, u.x.array)
        states.append(values.ravel())
        residuals.append(result.residual_norm)
    # both are the free-swollen disk, solved to ‖∇E‖ ≤ atol each: they may differ by a rigid
    # motion, and otherwise by at most (‖g₁‖ + ‖g₂‖)/λ, λ the lowest non-rigid eigenvalue of
    # H (computed on a serial copy of the same problem)
    serial_u, serial = _swelling_disk(MPI.COMM_SELF, 1 / 20)
    assert serial.solve().converged
    Xs = serial_u.function_space.tabulate_dof_coordinates()[:, :2]
    dist, match = cKDTree(Xs).query(X)  # the same mesh: nodes agree to round-off
    assert dist.max() < 1e-12
    dofs = (2 * match[:, None] + np.arange(2)).ravel()
    H = serial_hessian(serial)[dofs][:, dofs]
    Q = rigid_modes(X + serial_u.x.array.reshape(-1, 2)[match], np.zeros(len(X)),
                    rotations=True)
    bound = difference_bound(residuals, lowest_eigenvalue_without(H, Q))
    diff = np.linalg.norm(remove_modes(states[1] - states[0], Q))
    assert diff <= bound


def _garbage_entries(capfd, comms) -> list[int]:
    """Entries of PETSc's garbage on each rank of each of ``comms`` (printed by rank 0)."""
    from petsc4py import PETSc

    capfd.readouterr()
    for comm in comms:
        PETSc.garbage_view(comm)
    text = capfd.readouterr().out
    import re

    return [int(n) for n in re.findall(r"Total entries: (\d+)", text)]


@pytest.mark.parallel
def test_solves_leave_no_petsc_garbage(capfd):
    """petsc4py destroys an object of a parallel communicator only in a collective cleanup:
    without one after every solve, each matrix replaced when the contact couplings change
    stayed allocated (a 2-rank compression of 64 particles reached 4.9 GB per rank)."""
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.model import PackingModel

    comm = MPI.COMM_WORLD
    model = PackingModel(PackingConfig(n=2, seed=2, n_omega=1 / 20, surface_spacing=0.1),
                         comm)
    comms = (model.comm, model.V.dofmap.index_map.comm)
    for s in (0.99, 0.98):  # each step changes the state, the second the couplings too
        model.deform_affine([s, s])
        model.contact.rebuild_candidates()
        result = model.equilibrate()
        assert result.converged and result.iterations > 0
        entries = comm.bcast(_garbage_entries(capfd, comms), root=0)  # rank 0 prints all
        assert len(entries) == comm.size * len(comms)
        assert entries == [0] * len(entries)
    model.close()


def test_a_residual_that_is_not_finite_ends_the_energy_phase():
    # the convergence test of the energy phase must name the reason this petsc4py knows
    # (the name changed between releases); the line search of newtonls usually stops first
    mesh = distorted_unit_square(MPI.COMM_SELF, 2)
    V = fem.functionspace(mesh, ("Lagrange", 1, (2,)))
    u = fem.Function(V)
    u.interpolate(lambda x: 0.5 * x[:2])
    eq = Equilibrium(u, _energy(u, 1 / 20), items=[JacobianDomain(u)])
    snes = eq._snes(1)
    names = vars(PETSc.SNES.ConvergedReason)
    expected = names.get("DIVERGED_FUNCTION_NANORINF", names.get("DIVERGED_FNORM_NAN"))
    for bad in (np.nan, np.inf):
        reason = eq._phase1_converged(snes, 1, (0.0, 0.0, bad))
        assert reason == expected and reason < 0
    eq.close()


def test_the_line_search_energy_is_the_change_resolved_below_the_energys_own_round_off():
    # nine swollen particles of the softest network (NΩ = 1/754): |E| ≈ 3e4 NkT. Along a
    # direction from the start of a solve the exact change is the integral of ∇E·d (6-point
    # Gauss: exact to round-off for these short paths); the difference of two energies cannot
    # beat about one unit in the last place of E (it measures 13–20 of them here), the
    # line-search energy must
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.model import PackingModel

    model = PackingModel(PackingConfig(n=3, seed=3, n_omega=1 / 754, surface_spacing=0.1),
                         MPI.COMM_SELF)
    eq = model.solver
    model.deform_affine([0.99, 0.99])
    assert eq.solve().converged
    u0 = model.u.x.array.copy()
    n = eq.assemble_residual().array.size
    d = np.random.default_rng(0).standard_normal(n) * 1e-3

    def at(t):
        model.u.x.array[:] = u0
        model.u.x.array[:n] += t * d
        model.u.x.scatter_forward()
        eq.refresh()

    at(0.0)
    energy, change = eq.energy(), eq.energy_change()
    ulp = np.finfo(float).eps * abs(energy)
    assert abs(change - (energy - eq._E_start)) <= 1e3 * ulp  # the change from the start
    nodes, weights = np.polynomial.legendre.leggauss(6)
    errors = []
    for t in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
        exact = 0.0
        for x, w in zip(nodes, weights, strict=True):
            at(0.5 * t * (x + 1.0))
            exact += 0.5 * t * w * (eq.assemble_residual().array @ d)
        at(t)
        errors.append(abs(eq.energy_change() - change - exact) / ulp)
    assert max(errors) < 1.0, errors
    model.close()


def test_a_tolerance_below_the_residuals_round_off_is_met_at_that_floor_within_the_window():
    # a free disk converges far below atol = 1e-9, to about half the round-off floor of its
    # residual; with atol under the floor no Newton step meets SNES's own test (the line
    # search fails), so the tests accept the floor where it is within FLOOR_WINDOW of atol
    from hydrogel_dolfinx.solver.minimiser import FLOOR_WINDOW

    u, eq = _swelling_disk(MPI.COMM_WORLD, 1 / 20)
    assert eq.solve().converged
    floor = eq.residual_floor()
    assert 0 < floor < 1e-9
    for fraction, accepted in ((1 / 3, True), (1 / (3 * FLOOR_WINDOW), False)):
        eq.atol = fraction * floor
        u.x.array[:] *= 1.01
        u.x.scatter_forward()
        eq.refresh()
        result = eq.solve()
        assert result.converged is accepted
        if accepted:
            assert result.reason > 0 and result.residual_floor is not None
            assert eq.atol < result.residual_norm <= result.residual_floor
    eq.close()


class _Wall:
    """One dof kept below ``limit`` (fraction to the boundary 0.9) and pulled towards it by a
    constant force: past the wall the energy would keep falling, as where node pairs let a
    surface node press into another particle."""

    def __init__(self, dof: int, limit: float, force: float):
        self.dof, self.limit, self.force = dof, limit, force

    def update(self, u):
        self.x = u.x.array[self.dof]

    def energy(self):
        return -self.force * self.x

    def add_residual(self, b):
        b.array[self.dof] -= self.force

    def add_jacobian(self, A):
        pass

    def insert_sparsity(self, pattern):
        pass

    def max_step(self, u, du):
        move = du.x.array[self.dof]
        gap = self.limit - u.x.array[self.dof]
        return 1.0 if move <= 0.9 * gap else 0.9 * gap / move  # inf gap: 1

    def admissible(self):
        return self.x < self.limit


@pytest.mark.parametrize("room", [0.01, 10.0])
def test_a_solve_pressed_onto_the_edge_of_the_model_stops_early(room, monkeypatch):
    # a free disk, swollen, with its rightmost node pulled outwards: with room the pull finds
    # an equilibrium; against a wall just beyond the node the iterates converge onto the wall
    # with the gradient finite, and the solve must say so within a few iterations of getting
    # there, not spend its budget
    from hydrogel_dolfinx.solver import minimiser

    monkeypatch.setattr(minimiser, "PINNED_ITERATIONS", 5)
    comm = MPI.COMM_SELF
    mesh = disk_mesh(comm, h=0.2)
    V = fem.functionspace(mesh, ("Lagrange", 1, (2,)))
    u = fem.Function(V)
    stretch = np.sqrt(free_swelling_ratio(1 / 20))
    u.interpolate(lambda x: (stretch - 1.0) * np.vstack([x[0] - 0.3, x[1] + 0.2]))
    x = V.tabulate_dof_coordinates()[:, 0]
    right, left = int(np.argmax(x)), int(np.argmin(x))
    wall = _Wall(2 * right, u.x.array[2 * right] + room, force=0.5)
    hold = _Wall(2 * left, np.inf, force=-0.5)  # no net force: the disk stays put
    eq = Equilibrium(u, _energy(u, 1 / 20), items=[JacobianDomain(u), wall, hold])
    result = eq.solve()
    if room > 1.0:
        assert result.converged and not result.pinned
    else:
        assert not result.converged and result.pinned and result.reason < 0
        assert result.iterations < 40
        assert wall.limit - 1e-3 < u.x.array[2 * right] < wall.limit  # pressed onto the wall
        assert result.residual_norm > 0.1  # the pull is not balanced there
    eq.close()
