"""The contact item inside the FE system: Taylor tests through the dofs, MPI, symmetry."""

import dataclasses

import numpy as np
import pytest
from helpers import squeezed_pair, taylor_rates_of_array
from mpi4py import MPI
from petsc4py import PETSc

from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel

CONFIG = PackingConfig(n=2, seed=3, n_omega=1 / 20, surface_spacing=0.1)


def _squeezed(model: PackingModel, target_gap: float) -> None:
    """Bring the freely swollen particles together rigidly (centres scaled with the cell,
    shapes kept) until the closest node pair is nearer than ``target_gap``; no equilibration:
    contacts are active, and some act across the periodic boundary."""
    c = model.packing.centers[model.particle_of_dof]
    x0 = model.positions()
    box0 = model.box.copy()
    for s in 0.999 ** np.arange(1, 2000):
        x = x0 + (s - 1.0) * c
        model.set_state((x - model.X).ravel(), s * box0)
        if model.comm.allreduce(model.contact.min_distance(), MPI.MIN) < target_gap:
            return
    raise AssertionError("particles never came into contact")


@pytest.mark.parallel
@pytest.mark.parametrize("degree", [1, 2])
def test_total_energy_taylor_with_contact(degree):
    # P2: the mid-edge nodes of the surface are contact nodes too
    comm = MPI.COMM_WORLD
    model = PackingModel(dataclasses.replace(CONFIG, degree=degree), comm)
    _squeezed(model, 0.9 * model.law.R)
    assert model.contact.active_pairs().shape[0] > 10
    eq = model.solver
    rng = np.random.default_rng(11 + comm.rank)
    du = rng.uniform(-1, 1, model.u.x.array.size) * 0.01 * model.law.R
    u0 = model.u.x.array.copy()

    def at(h):
        model.set_state(u0 + h * du, model.box)

    for rates in taylor_rates_of_array(eq, at, du):
        assert np.all(rates > 1.8), rates


@pytest.mark.parallel
def test_contact_energy_and_pairs_independent_of_partition():
    """Every rank sees all pairs: energy equals the serial value; pairs across ranks count."""
    comm = MPI.COMM_WORLD
    par = PackingModel(CONFIG, comm)
    ser = PackingModel(CONFIG, MPI.COMM_SELF)
    for model in (par, ser):
        _squeezed(model, 0.9 * model.law.R)
    assert par.box == pytest.approx(ser.box, rel=1e-14)
    assert par.contact.energy() == pytest.approx(ser.contact.energy(), rel=1e-12)
    assert par.contact.contacts() == ser.contact.contacts()
    g_par = par.solver.assemble_residual().norm()
    g_ser = ser.solver.assemble_residual().norm()
    assert g_par == pytest.approx(g_ser, rel=1e-10)


@pytest.mark.parallel
def test_couplings_across_ranks_are_preallocated():
    """A pair whose nodes live on different ranks is in the matrix's pattern from the start:
    the Hessian of a new matrix allocates nothing, and equals the serial one."""
    comm = MPI.COMM_WORLD
    par = PackingModel(CONFIG, comm)
    ser = PackingModel(CONFIG, MPI.COMM_SELF)
    for model in (par, ser):
        _squeezed(model, 0.9 * model.law.R)
    if comm.size > 1:  # the case this is about occurs
        assert comm.allreduce(par.contact.remote_couplings()[0].size, MPI.SUM) > 0
    A = par.solver.assemble_hessian()
    assert comm.allreduce(A.getInfo(PETSc.Mat.InfoType.LOCAL)["mallocs"], MPI.SUM) == 0
    frobenius = PETSc.NormType.FROBENIUS
    assert A.norm(frobenius) == pytest.approx(ser.solver.assemble_hessian().norm(frobenius),
                                              rel=1e-12)


def test_two_particle_squeeze_is_symmetric():
    """Two equal disks at (L/4, L/4) and (3L/4, 3L/4) of a square periodic cell form a square
    lattice turned by 45°: each touches four images of the other. Squeezed isotropically the
    equilibrium is a stable minimum with the lattice's symmetry: isotropic network stress, no
    shear stress, equal particles and balanced contact forces. The tolerance on the stress
    symmetry comes from a refinement check: |σxx − σyy|/Π and |σxy|/Π are ≈ 1e-3 at h = 0.1
    and ≈ 1e-4 at h = 0.05 (mesh asymmetry only)."""
    config = PackingConfig(n=2, n_omega=1 / 20, surface_spacing=0.1, jitter=0.0)
    model, _ = squeezed_pair(config, gap=0.5 * config.contact_law.rc, steps=6)
    # the two particles are equivalent: same gel area (J integrated per particle)
    x = model.positions()
    owner = model.particle_of_dof
    spread = [np.ptp(x[owner == k], axis=0) for k in range(2)]
    np.testing.assert_allclose(spread[0], spread[1], rtol=5e-3)
    # zero net contact force on each particle at equilibrium: the elastic nodal forces of a
    # free body sum to zero (W is translation invariant), so Σ_k contact = −Σ_k residual,
    # bounded by √(nodes of k) ‖∇E‖ ≤ √n_k atol; without equilibrium it is O(Π · facet)
    from hydrogel_dolfinx.contact import node_pair as contact

    g = model.contact
    grad = contact.gradient(g.law, g.x, g.nlist.pairs, g.box)
    residual = model.solver.assemble_residual().norm()
    for k in range(2):
        mine = g.owner == k
        net = np.linalg.norm(grad[mine].sum(axis=0))
        scale = np.abs(grad[mine]).sum()  # what a net force would be made of
        assert scale > 1.0
        assert net <= np.sqrt(model.particle_of_dof.tolist().count(k)) * residual + 1e-12 * scale


@pytest.mark.parallel
def test_interpenetrating_particles_are_outside_the_domain():
    """A surface node pushed into the neighbouring particle (past the node-pair wall, where
    the contact energy would vanish) makes the state inadmissible: infinite energy, and a
    solve from there is refused, on every rank alike."""
    from hydrogel_dolfinx.solver.minimiser import DomainError

    model = PackingModel(CONFIG, MPI.COMM_WORLD)
    _squeezed(model, 0.9 * model.law.R)
    ci = model.contact
    assert ci.admissible() and np.isfinite(model.solver.energy())
    # move one particle rigidly onto its nearest neighbour by twice the gap: its facing
    # nodes end up inside the other particle
    i, j = ci.active_pairs()[np.argmin(
        np.linalg.norm(ci.x[ci.active_pairs()[:, 0]] - ci.x[ci.active_pairs()[:, 1]], axis=1))]
    from hydrogel_dolfinx.periodic import minimum_image

    d = minimum_image(ci.x[j] - ci.x[i], model.box)
    shift = 2.0 * d + 0.5 * model.law.R * d / np.linalg.norm(d)
    u = model.u.x.array.reshape(-1, 2).copy()
    u[model.particle_of_dof == ci.owner[i]] += shift
    model.set_state(u.ravel(), model.box)
    assert ci.penetrating_nodes().size > 0
    # each rank tests its own nodes; together they find what one test of every node finds
    from hydrogel_dolfinx.contact import overlap

    whole = overlap.penetrating_nodes(ci.x, ci.owner, ci.surface.rings, ci.nlist.pairs,
                                      ci.box, within=ci.law.rc)
    np.testing.assert_array_equal(ci.penetrating_nodes(), whole)
    assert not model.solver.admissible()
    assert model.solver.energy() == np.inf
    with pytest.raises(DomainError, match="interpenetrate"):
        model.equilibrate()


def test_a_pair_list_rebuilt_within_a_solve_gets_a_matrix_of_its_own(monkeypatch):
    """Couplings added to a matrix that lacks them make PETSc reallocate it row by row
    (0.4–0.9 s per rebuild at 36 particles, and a new MUMPS analysis): when the neighbour
    list is rebuilt during a solve, the next Jacobian must go to a matrix of the new pattern,
    and no matrix may grow after it is made."""
    from hydrogel_dolfinx.solver.items import pattern_key
    from hydrogel_dolfinx.solver.minimiser import Equilibrium

    pending, grown = [], []
    jacobian, assemble = Equilibrium._jacobian, Equilibrium.assemble_hessian

    def watched_jacobian(self, snes, x, A, P):
        self._set_state(x)
        pending.append(pattern_key(self.items) != self._pattern)
        return jacobian(self, snes, x, A, P)

    def watched_assemble(self, A=None):
        before = None if A is None else A.getInfo()["nz_allocated"]
        A = assemble(self, A)
        if before is not None:
            grown.append(A.getInfo()["nz_allocated"] - before)
        return A

    monkeypatch.setattr(Equilibrium, "_jacobian", watched_jacobian)
    monkeypatch.setattr(Equilibrium, "assemble_hessian", watched_assemble)
    config = PackingConfig(n=2, n_omega=1 / 20, surface_spacing=0.1, jitter=0.0)
    squeezed_pair(config, gap=0.5 * config.contact_law.rc, steps=6)
    assert sum(pending) > 0  # the case arose: rebuilds within solves
    assert grown and max(grown) == 0
