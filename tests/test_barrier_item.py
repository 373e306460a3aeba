"""The barrier contact inside the FE system: Taylor tests through the dofs (across the periodic
boundary, and for a surface folded onto itself), MPI, symmetry, no intersection ever, errors."""

import dataclasses

import numpy as np
import pytest
from helpers import squeezed_pair, taylor_rates_of_array
from mpi4py import MPI

from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.packing import Packing
from hydrogel_dolfinx.parameters import ParameterError
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

CONFIG = PackingConfig(n=2, seed=3, n_omega=1 / 20, surface_spacing=0.1, contact="barrier",
                       barrier_width=0.05)
BARRIERS = ("barrier", "smooth-barrier")  # the plain pair sum and the partition of unity


@pytest.fixture(params=BARRIERS)
def config(request):
    return dataclasses.replace(CONFIG, contact=request.param)


def _squeezed(model: PackingModel, target_gap: float) -> None:
    """Bring the free-swollen particles together rigidly (centres scaled with the cell) until
    the closest vertex–edge pair is nearer than ``target_gap``; some act across the boundary."""
    c = model.packing.centers[model.particle_of_dof]
    x0, box0 = model.positions(), model.box.copy()
    for s in 0.999 ** np.arange(1, 3000):
        model.set_state((x0 + (s - 1.0) * c - model.X).ravel(), s * box0)
        if model.contact.min_distance() < target_gap:
            return
    raise AssertionError("particles never came into contact")


def _taylor(model, du):
    u0 = model.u.x.array.copy()

    def at(h):
        model.set_state(u0 + h * du, model.box)

    return taylor_rates_of_array(model.solver, at, du)


@pytest.mark.parallel
def test_total_energy_taylor_with_the_barrier_across_the_boundary(config):
    comm = MPI.COMM_WORLD
    model = PackingModel(config, comm)
    _squeezed(model, 0.5 * config.barrier_width)
    contact = model.contact
    assert len(contact.active_pairs()) > 10 and contact.energy() > 0
    # pairs between particles that meet across a side of the cell
    x, owner = contact.x, contact.owner
    far = [np.abs(x[owner == k].mean(0) - x[owner == m].mean(0)) > 0.5 * model.box
           for k, m in contact.contacts()]
    assert any(np.any(f) for f in far)
    rng = np.random.default_rng(11 + comm.rank)
    du = rng.uniform(-1, 1, model.u.x.array.size) * 0.05 * config.barrier_width
    for rates in _taylor(model, du):
        assert np.all(rates > 1.8), rates


def test_taylor_of_a_surface_folded_onto_itself():
    # one particle's surface: a node pushed across to within d̂/2 of the node opposite it, more
    # than m positions away along the ring (self-contact). The gel elements at the node are
    # inverted by that, so the barrier item is tested alone, through the same dofs. (The smooth
    # barrier counts only pairs outside an edge's line; its fold is a kernel test, through the
    # same item code, in test_barrier.py)
    import ufl
    from dolfinx import fem

    from hydrogel_dolfinx.solver.minimiser import Equilibrium

    model = PackingModel(dataclasses.replace(CONFIG, clearance=20.0), MPI.COMM_SELF)
    contact = model.contact
    ring = contact.surface.rings[0]
    i, j = ring[0], ring[len(ring) // 2]
    x = contact.x
    target = x[j] + 0.5 * CONFIG.barrier_width * (x[i] - x[j]) / np.linalg.norm(x[i] - x[j])
    u = model.u.x.array.reshape(-1, 2).copy()
    dof = np.flatnonzero(np.all(np.isclose(model.X, contact.surface.X[i], atol=1e-12), axis=1))
    assert dof.size == 1
    u[dof[0]] += target - x[i]
    model.u.x.array[:] = u.ravel()
    zero = fem.Constant(model.mesh, 0.0) * ufl.inner(model.u, model.u) * ufl.dx
    alone = Equilibrium(model.u, zero, items=[contact])
    alone.refresh()
    assert contact.kernel.self_contacts() > 0 and contact.energy() > 0
    u0 = model.u.x.array.copy()
    du = np.random.default_rng(5).uniform(-1, 1, u0.size) * 0.02 * CONFIG.barrier_width

    def at(h):
        model.u.x.array[:] = u0 + h * du
        alone.refresh()

    for rates in taylor_rates_of_array(alone, at, du):
        assert np.all(rates > 1.8), rates


@pytest.mark.parallel
def test_barrier_energy_and_forces_independent_of_partition(config):
    comm = MPI.COMM_WORLD
    par, ser = PackingModel(config, comm), PackingModel(config, MPI.COMM_SELF)
    for model in (par, ser):
        _squeezed(model, 0.5 * config.barrier_width)
    assert par.box == pytest.approx(ser.box, rel=1e-14)
    assert par.contact.energy() == pytest.approx(ser.contact.energy(), rel=1e-12)
    assert par.contact.contacts() == ser.contact.contacts()
    g_par, g_ser = (m.solver.assemble_residual().norm() for m in (par, ser))
    assert g_par == pytest.approx(g_ser, rel=1e-10)


def test_hessian_after_new_candidates_is_that_of_a_fresh_model(config):
    """The Hessian's layout is kept while the candidates are (the smooth kernel's); after they
    change, the matrix is the one a model built at that state assembles, bit for bit."""
    model = PackingModel(config, MPI.COMM_SELF)
    _squeezed(model, 0.5 * config.barrier_width)
    model.solver.assemble_hessian()  # lays out the Hessian of these candidates
    rng = np.random.default_rng(3)
    u = model.u.x.array + 0.02 * config.barrier_width * rng.standard_normal(model.u.x.array.size)
    pattern = model.contact.kernel.hessian_pattern()
    model.set_state(u, model.box)
    model.contact.rebuild_candidates()
    assert pattern is None or model.contact.kernel.hessian_pattern() != pattern
    fresh = PackingModel(config, MPI.COMM_SELF)
    fresh.set_state(u, model.box)
    fresh.contact.rebuild_candidates()
    kept, new = (m.solver.assemble_hessian().getValuesCSR() for m in (model, fresh))
    assert all(np.array_equal(a, b) for a, b in zip(kept, new, strict=True))


@pytest.mark.parametrize("contact", BARRIERS)
def test_two_particle_squeeze_is_symmetric(contact):
    """Two equal disks at (L/4, L/4), (3L/4, 3L/4) of a square cell: a square lattice turned by
    45°, each touching four images of the other. Squeezed isotropically, the equilibrium keeps
    the lattice's symmetry: isotropic network stress and no shear stress, to the mesh's own
    asymmetry (as for node pairs: ≈ 1e-3 Π at h = 0.1)."""
    config = PackingConfig(n=2, n_omega=1 / 20, surface_spacing=0.1, jitter=0.0,
                           contact=contact, barrier_width=0.05)
    # the symmetric start meets closest-feature changes often: a larger Newton budget
    _, row = squeezed_pair(config, gap=2 * config.barrier_width, steps=8, max_it=100)
    P = row["pressure"]
    # the skin left by the barrier is of order d̂ over the particle size, far below node pairs'
    assert row["skin_fraction"] < 0.2 * CONFIG.contact_law.R
    # the contact layer carries a stress of order gap/size of the network's
    assert 0 < row["pressure_contact"] < 0.05 * P


def test_a_step_into_another_particle_is_cut_before_contact(config):
    model = PackingModel(config, MPI.COMM_SELF)
    _squeezed(model, 0.9 * config.barrier_width)
    contact = model.contact
    assert model.solver.admissible()
    # push one particle rigidly into its nearest neighbour by a whole swollen radius
    v, e = contact.active_pairs()[np.argmin(contact.kernel.active_distances())]
    k = contact.owner[v]
    other = contact.owner[contact.kernel.edges[e, 0]]
    direction = contact.x[contact.owner == other].mean(0) - contact.x[contact.owner == k].mean(0)
    direction /= np.linalg.norm(direction)
    du = np.zeros_like(model.u.x.array).reshape(-1, 2)
    du[model.particle_of_dof == k] = np.sqrt(config.j0) * direction
    from dolfinx import fem

    step = fem.Function(model.V)
    step.x.array[:] = du.ravel()
    alpha = contact.max_step(model.u, step)
    impact = alpha / contact.margin  # ipctk's time of impact along the step
    # the push (a swollen radius) cannot meet the other surface before closing the smallest
    # gap, and is cut well before its end (that the cut is tight is checked below: 5 % past it
    # the surfaces cross)
    assert contact.min_distance() < impact * np.sqrt(config.j0) and impact < 0.5
    u0 = model.u.x.array.copy()
    model.set_state(u0 + alpha * du.ravel(), model.box)
    assert model.solver.admissible() and contact.min_distance() > 0
    # a little past the impact, and the full step, cross: outside the model
    for fraction in (1.05 * impact, 1.0):
        model.set_state(u0 + fraction * du.ravel(), model.box)
        assert not model.solver.admissible() and model.solver.energy() == np.inf


@pytest.fixture(scope="module", params=BARRIERS)
def barrier_run(tmp_path_factory, request):
    """A barrier compression to φ = 1.12 (files only: tests copy or read it), and its config."""
    config = dataclasses.replace(CONFIG, contact=request.param)
    out = tmp_path_factory.mktemp("barrier") / "run"
    compress(config, CompressionControl(target_pressure=None, target_phi=1.12, shear_eps=None),
             out, comm=MPI.COMM_SELF, progress=False)
    return out, config


def test_compression_never_accepts_an_intersecting_state(barrier_run, tmp_path):
    import shutil

    from hydrogel_dolfinx.storage.rundir import read_table

    source, config = barrier_run
    run = tmp_path / "run"
    shutil.copytree(source, run)
    before = read_table(run / "compression.csv")
    # resumed and extended: the rows already there stay, the new ones follow (the run's last
    # state may overshoot φ = 1.12 by a step: the target follows it; the fixture stops low
    # because the steps past φ ≈ 1.15 cost 16-58 Newton iterations each on this packing)
    target = before[-1]["phi"] + 0.02
    rows = compress(config, CompressionControl(target_pressure=None, target_phi=target,
                                               shear_eps=None),
                    run, comm=MPI.COMM_SELF, progress=False, resume=True)
    assert rows[-1]["phi"] >= target and len(rows) > len(before)
    assert [r["phi"] for r in rows[: len(before)]] == [r["phi"] for r in before]
    assert all(r["snes_reason"] > 0 and r["negative_eigenvalues"] == 0 for r in rows)
    assert all(r["min_gap_over_dhat"] > 0 for r in rows)
    model = PackingModel.from_run(run, comm=MPI.COMM_SELF)
    assert model.solver.admissible()  # the saved state: no surfaces crossing
    # the node-pair law at this φ leaves a skin of ~0.2 of the cell (R = 0.6); the barrier
    # only gaps below d̂ = 0.05 and the voids not yet filled
    assert rows[-1]["skin_fraction"] < 0.1


def test_facet_partners_only_between_particles_that_touch(config):
    # the node rule's cut-off d̂ + the longest edge reaches particles that do not touch yet
    model = PackingModel(config, MPI.COMM_SELF)
    contact = model.contact
    c = model.packing.centers[model.particle_of_dof]
    x0, box0 = model.positions(), model.box.copy()
    for s in 0.999 ** np.arange(1, 3000):
        model.set_state((x0 + (s - 1.0) * c - model.X).ravel(), s * box0)
        if np.any(contact.reach_partners()[0] >= 0):
            break
    assert contact.contacts() == set()
    assert np.all(contact.facet_partners()[0] == -1)
    _squeezed(model, 0.5 * config.barrier_width)
    partner, reach = contact.facet_partners()
    assert reach == contact.reach_partners()[1]
    has = partner >= 0
    assert has.sum() > 10
    touching = contact.contacts()
    pairs = np.sort(np.c_[contact.owner[has], partner[has]], axis=1)
    assert {(int(k), int(m)) for k, m in pairs} <= touching
    model.close()


def test_state_analysis_works_on_a_barrier_state(barrier_run):
    from hydrogel_dolfinx.analysis.state import analyse_state, summary

    model = PackingModel.from_run(barrier_run[0], comm=MPI.COMM_SELF)
    a = analyse_state(model, 1e-4)
    s = summary(a)
    # a node's partner is the particle of its nearest edge of another particle within d̂, so
    # a facet joins particles in contact; every contact of this squeezed state (gaps ≈ 0.8 d̂,
    # long sides) is a facet; the identities hold as for node pairs
    facet_pairs = {f.particles for f in a.facets}
    assert facet_pairs == model.contact.contacts()
    assert s["pressure_particles"] == pytest.approx(s["pressure"], rel=1e-10)
    assert a.delaunay["mean_area"] == pytest.approx(1.0, abs=1e-9)


def test_bad_barrier_input_names_the_parameter():
    for kwargs, name in [({"barrier_width": 0.0}, "barrier_width"),
                         ({"barrier_width": -0.01}, "barrier_width"),
                         ({"barrier_width": 0.3}, "barrier_width"),
                         ({"barrier_pressure": 0.0}, "barrier_pressure"),
                         ({"degree": 2}, "degree"), ({"contact": "glue"}, "contact"),
                         ({"polish": "hard"}, "polish"),
                         ({"correction": "lazy"}, "correction")]:
        with pytest.raises(ParameterError) as err:
            dataclasses.replace(CONFIG, **kwargs)
        assert err.value.parameter == name
    # a packing whose swollen disks are closer than d̂: the barrier would act at the start
    stretch = np.sqrt(CONFIG.j0)
    tight = Packing(centers=np.array([[5.0, 5.0], [5.0 + 2 * stretch + 0.01, 5.0]]),
                    radii=np.array([1.0, 1.0]), species=np.array([0, 0]),
                    box=np.array([30.0, 30.0]), stretch=stretch)
    with pytest.raises(ParameterError, match="barrier_width .* larger than the gaps"):
        PackingModel(CONFIG, MPI.COMM_SELF, packing=tight)


def test_the_barriers_default_to_the_definite_polish():
    # node pairs keep the plain polish (the paper's model, and every node-pair run so far);
    # a barrier run saved before the option existed was plain, and resumes so
    assert PackingConfig().polish == "plain"
    for contact in ("barrier", "smooth-barrier"):
        assert PackingConfig(contact=contact).polish == "definite"
        assert PackingConfig(contact=contact, polish="plain").polish == "plain"
        saved = PackingConfig(contact=contact).as_dict()
        del saved["polish"]
        assert PackingConfig.from_dict(saved).polish == "plain"


def test_a_start_that_intersects_is_refused(tmp_path, monkeypatch):
    # jamming overlaps that the barrier model cannot start from: an error naming the option
    import hydrogel_dolfinx.model as model_module

    monkeypatch.setattr(model_module.PackingModel, "jamming_overlap", lambda self, r: 0.05)
    with pytest.raises(ParameterError, match="jamming_overlap"):
        compress(CONFIG, CompressionControl(target_pressure=1.0), tmp_path / "run",
                 comm=MPI.COMM_SELF, progress=False)



@pytest.mark.slow
def test_the_definite_polish_gets_a_stiff_barrier_past_jamming(tmp_path):
    # 16 particles, d̂ = 0.01, NΩ = 1/133, seed 1: with the plain polish the first state past
    # jamming stalls at ‖∇E‖ ≈ 2e-6 (Newton without inertia correction wanders over four
    # negative curvatures for 400 iterations); the definite polish must reach atol there and
    # a minimum, and the next compression step must follow
    config = PackingConfig(n=4, seed=1, n_omega=1 / 133, contact="smooth-barrier",
                           barrier_width=0.01, polish="definite")
    rows = compress(config, CompressionControl(target_pressure=1e-3, shear_eps=None),
                    tmp_path / "run", comm=MPI.COMM_SELF, progress=False)
    assert len(rows) >= 2 and rows[-1]["pressure"] >= 1e-3
    assert all(r["negative_eigenvalues"] == 0 for r in rows)


def test_the_minimum_along_cut_steps_reaches_the_same_squeezed_state():
    # the squeeze's collision-free steps cut Newton steps; starting their line search from
    # the energy's minimum along the cut step must end in a stable symmetric minimum too
    # (squeezed_pair checks both). The polygonal facets can rest a little shifted along each
    # other (another path, another of the nearly equal minima the mesh allows: 3e-4 Π here),
    # so Π agrees to the mesh's own asymmetry bound of squeezed_pair, 5e-3 Π
    config = PackingConfig(n=2, n_omega=1 / 20, surface_spacing=0.1, jitter=0.0,
                           contact="smooth-barrier", barrier_width=0.05)
    rows, cuts = {}, {}
    for search in ("backtrack", "minimum"):
        model, rows[search] = squeezed_pair(dataclasses.replace(config, cut_search=search),
                                            gap=2 * config.barrier_width, steps=8, max_it=100)
        cuts[search] = model.solver.cut_minima
        model.close()
    assert cuts["backtrack"] == 0 and cuts["minimum"] >= 1
    assert rows["minimum"]["pressure"] == pytest.approx(rows["backtrack"]["pressure"], rel=5e-3)
    with pytest.raises(ParameterError, match="cut_search"):
        dataclasses.replace(config, cut_search="exact")
