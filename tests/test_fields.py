"""Local fields (pressure, shear strain, non-affine displacement, centroids) and their
ParaView/PyVista output: exact homogeneous states, a compressed packing, MPI."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI
from scipy.spatial import cKDTree

from hydrogel_dolfinx.analysis.fields import (
    centroid_increments,
    local_fields,
    particle_centroids,
    shear_increment,
)
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.monolith import osmotic_pressure
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress
from hydrogel_dolfinx.storage.paraview import FieldWriter, read_back

# the coarse mesh: these tests check the mechanics, not the resolution
CONFIG = PackingConfig(n=2, seed=3, n_omega=1 / 20, surface_spacing=0.1)
D = np.array([1.0, -1.0])


def _owned(f: fem.Function) -> np.ndarray:
    return f.x.array[: f.function_space.dofmap.index_map.size_local * f.function_space.dofmap.bs]


@pytest.mark.parametrize("degree", [1, 2])
def test_homogeneous_states_give_exact_fields(degree, tmp_path):
    model = PackingModel(dataclasses.replace(CONFIG, degree=degree), MPI.COMM_SELF)
    # free swelling: every particle a free-swollen disk, σ = 0 (round-off of O(1/NΩ) terms)
    fields = local_fields(model)
    assert np.abs(fields["pressure"].x.array).max() < 1e-12
    tags = model.mesh_data.cell_tags
    particle = fields["particle"]
    for k in range(model.packing.n_particles):
        dofs = particle.function_space.dofmap.list[tags.find(k + 1), 0]
        assert np.all(particle.x.array[dofs] == k)
    # affine compression x → s x of every node: F = s √J0 I, so Π = Π_monolith(s² J0)
    s = 0.9
    model.deform_affine([s, s])
    expected = osmotic_pressure(s * s * CONFIG.j0, CONFIG.n_omega, CONFIG.chi)
    pressure = local_fields(model)["pressure"].x.array
    assert np.abs(pressure / expected - 1.0).max() < 1e-10
    # an affine increment δu = ε D x: ∇_x δu = ε D, so γ = 1 and no non-affine part
    eps = 1e-4
    du = (eps * model.positions() * D).ravel()
    fields = local_fields(model, du, eps, facet_counts=np.arange(4) + 3)
    assert np.abs(fields["shear_strain"].x.array - 1.0).max() < 1e-10
    assert np.abs(fields["nonaffine"].x.array).max() < 1e-15
    assert fields["nonaffine"].function_space is model.V
    assert np.array_equal(fields["n_facets"].x.array, fields["particle"].x.array + 3)
    # centroids commute with affine maps and rigid translations, exactly
    c = particle_centroids(model)
    assert np.abs(c - s * model.packing.centers).max() < 1e-12
    assert np.abs(centroid_increments(model, du) - eps * c * D).max() < 1e-15
    t = np.array([[0.1, -0.2], [0.3, 0.0], [-0.5, 0.25], [0.0, 1.0]])
    shift = t[model.particle_of_dof].ravel()
    assert np.abs(centroid_increments(model, shift) - t).max() < 1e-13
    for definition in ("j-weighted", "dry"):
        assert np.abs(centroid_increments(model, shift, definition) - t).max() < 1e-13
    # homogeneous swelling: the dry-mass centroid is the same point
    assert np.abs(particle_centroids(model, dry=True) - c).max() < 1e-12
    # a dilating, non-affine δu: the exact increment is the derivative of the centroid (its
    # error against the central difference is O(h²)), the J-weighted mean of δu is not
    x0 = model.positions()
    field = np.column_stack([x0[:, 0] ** 2, x0[:, 0] * x0[:, 1]])
    diff = _centroid_difference(model, field, 1e-5)
    exact = centroid_increments(model, field.ravel())
    weighted = centroid_increments(model, field.ravel(), "j-weighted")
    scale = np.abs(diff).max()
    assert np.abs(exact - diff).max() < 1e-7 * scale
    assert np.abs(weighted - diff).max() > 1e-2 * scale
    # the writer takes P1 and P2 fields (vector fields at the vertices)
    with FieldWriter(tmp_path / "homogeneous.pvd", model) as writer:
        writer.write(0.0, fields)
    data = read_back(tmp_path / "homogeneous.pvd")
    assert data["cells"].shape[0] == model.mesh.topology.index_map(2).size_global
    assert data["points"].shape[0] == model.mesh.geometry.index_map().size_global
    assert np.abs(data["cell_data"]["shear_strain"] - 1.0).max() < 1e-10
    assert np.abs(data["point_data"]["nonaffine"]).max() < 1e-15


def test_free_swollen_centroids_are_the_packing_centres():
    """The triangulated disk is exactly its boundary polygon (interior triangles only split
    it), so its area centroid is the polygon's. Gmsh spaces the nodes of a circle of
    constant target size uniformly, which makes the polygon regular (checked below), and a
    regular polygon's centroid is the centre: only round-off remains. (Without that symmetry
    the bound would be the segment area h³/12R per edge moved by ~R, i.e. ~s h²/6 ≈ 3e-3.)"""
    model = PackingModel(CONFIG, MPI.COMM_SELF)
    contact = model.contact
    for k in range(model.packing.n_particles):
        d = contact.surface.X[contact.owner == k] - model.packing.centers[k]
        angle = np.sort(np.arctan2(d[:, 1], d[:, 0]))
        gaps = np.diff(np.r_[angle, angle[0] + 2 * np.pi])
        assert np.ptp(gaps) < 1e-12 and np.ptp(np.linalg.norm(d, axis=1)) < 1e-12
    c = particle_centroids(model)
    # measured 1.6e-14; the tolerance is round-off on coordinates of size ~L = 16
    assert np.abs(c - model.packing.centers).max() < 1e-12 * model.box.max()


@pytest.fixture(scope="module")
def compressed_run(tmp_path_factory):
    """A compressed packing, shared as files: each test builds its own model."""
    out = tmp_path_factory.mktemp("fields") / "run"
    compress(CONFIG, CompressionControl(target_phi=1.2, shear_eps=None), out,
             comm=MPI.COMM_SELF, progress=False)
    return out


@pytest.fixture
def compressed(compressed_run):
    return PackingModel.from_run(compressed_run, comm=MPI.COMM_SELF)


def _cell_areas(model) -> np.ndarray:
    Q = fem.functionspace(model.mesh, ("DG", 0))
    J = ufl.det(ufl.Identity(2) + ufl.grad(model.u))
    form = fem.form(J * ufl.TestFunction(Q) * ufl.dx(metadata={"quadrature_degree": 2}))
    return fem.assemble_vector(form).array


def test_shear_increment_converges_and_restores_the_state(compressed, monkeypatch):
    model = compressed
    u0, box0 = model.get_state()
    eps = 1e-4
    du, result = shear_increment(model, eps)
    assert result.converged and result.residual_norm <= model.config.atol
    assert np.array_equal(model.u.x.array, u0) and np.array_equal(model.box, box0)
    assert model.solver.assemble_residual().norm() <= model.config.atol
    fields = local_fields(model, du, eps)
    # the network pressure of measure() is the area average of the element pressures
    area = _cell_areas(model)
    mean = np.sum(area * fields["pressure"].x.array) / area.sum()
    assert mean == pytest.approx(model.observables()["pressure"], rel=1e-12)
    # the increment is a real response: O(ε L) in size, not affine
    scale = eps * model.box.max()
    assert 0.1 * scale < np.abs(du).max() < 10 * scale
    assert np.abs(fields["nonaffine"].x.array).max() > 0.01 * scale
    # a failed solve raises, and still leaves the state as found
    real = model.solver.solve
    monkeypatch.setattr(model.solver, "solve",
                        lambda: dataclasses.replace(real(), converged=False))
    with pytest.raises(RuntimeError, match="did not converge"):
        shear_increment(model, eps)
    assert np.array_equal(model.u.x.array, u0) and np.array_equal(model.box, box0)


def _wrapped_positions(model) -> np.ndarray:
    """Current positions of the (P1) dofs, each particle moved by the lattice vector that
    brings its centroid into the cell."""
    box = model.box
    shift = -np.floor(particle_centroids(model) / box) * box
    return model.positions() + shift[model.particle_of_dof]


def test_writer_round_trip(compressed, tmp_path):
    model = compressed
    u0, box0 = model.get_state()
    geometry = model.mesh.geometry.x.copy()
    eps = 1e-4
    du, _ = shear_increment(model, eps)
    # the same equilibrium with particle 0 moved by −Lx (a periodic image): display must wrap
    moved = u0.reshape(-1, 2).copy()
    moved[model.particle_of_dof == 0, 0] -= box0[0]
    path = tmp_path / "fields.pvd"
    with FieldWriter(path, model) as writer:
        writer.write(0.0, local_fields(model, du, eps, facet_counts=np.ones(4)))
        model.set_state(moved.ravel(), box0)
        assert particle_centroids(model)[0, 0] < 0
        fields = local_fields(model, du, eps, facet_counts=np.ones(4))
        writer.write(1.0, fields)
    model.set_state(u0, box0)
    assert np.array_equal(model.mesh.geometry.x, geometry)  # the solver's reference is intact

    data = read_back(path)
    assert data["time"] == 1.0
    n_cells = model.mesh.topology.index_map(2).size_global
    assert data["cells"].shape == (n_cells, 3)
    assert set(data["cell_data"]) == {"pressure", "particle", "n_facets", "shear_strain"}
    # nodes: the wrapped current positions, each once
    model.set_state(moved.ravel(), box0)
    expected = _wrapped_positions(model)
    model.set_state(u0, box0)
    assert data["points"].shape == expected.shape
    dist, node = cKDTree(expected).query(data["points"])
    assert dist.max() < 1e-12 and np.unique(node).size == node.size
    # cells: matched by their vertices, then every cell value compared
    cells = model.V.dofmap.list  # P1: dofs are the vertices, in the geometry's order
    key = {tuple(sorted(c)): i for i, c in enumerate(cells)}
    order = np.array([key[tuple(sorted(node[c]))] for c in data["cells"]])
    # VTKFile writes ASCII with 16 significant digits: equal up to the last digit
    for name in ("pressure", "particle", "shear_strain"):
        values = fields[name].x.array[fields[name].function_space.dofmap.list[order, 0]]
        np.testing.assert_allclose(data["cell_data"][name], values, rtol=1e-14, atol=0,
                                   err_msg=name)
    np.testing.assert_allclose(data["point_data"]["nonaffine"],
                               fields["nonaffine"].x.array.reshape(-1, 2)[node],
                               rtol=1e-14, atol=1e-20)


def _perturbed_state(model) -> None:
    """A deterministic, partition-independent non-uniform state: free swelling, compressed by
    5 %, plus a smooth displacement of the dry coordinates (J stays > 3.4)."""
    model.deform_affine([0.95, 0.95])
    X = model.X
    wave = np.column_stack([np.sin(X[:, 1] / 2.0), np.cos(X[:, 0] / 3.0)])
    model.set_state(model.u.x.array + wave.ravel(), model.box)


@pytest.mark.parallel
def test_parallel_file_matches_serial_fields(tmp_path_factory):
    comm = MPI.COMM_WORLD
    base = Path(comm.bcast(str(tmp_path_factory.mktemp("out")) if comm.rank == 0 else None))
    model = PackingModel(CONFIG, comm)
    _perturbed_state(model)
    with FieldWriter(base / "par.pvd", model) as writer:
        for step in range(2):
            writer.write(float(step), local_fields(model))
    with FieldWriter(base / "par.bp", model) as writer:  # ADIOS2 output works in parallel too
        writer.write(0.0, local_fields(model))
    comm.barrier()
    if comm.rank == 0:
        serial = PackingModel(CONFIG, MPI.COMM_SELF)
        _perturbed_state(serial)
        fields = local_fields(serial)
        data = read_back(base / "par.pvd")
        assert (base / "par.bp").is_dir()
        pressure = np.sort(data["cell_data"]["pressure"])
        reference = np.sort(_owned(fields["pressure"]))
        assert pressure.size == reference.size and np.ptp(reference) > 0.05
        np.testing.assert_allclose(pressure, reference, rtol=1e-10, atol=0)
        assert np.array_equal(np.sort(data["cell_data"]["particle"]),
                              np.sort(_owned(fields["particle"])))
        dist, _ = cKDTree(_wrapped_positions(serial)).query(data["points"])
        assert data["points"].shape[0] == serial.X.shape[0] and dist.max() < 1e-12
    comm.barrier()


def _centroid_difference(model, field, h):
    """(c(u + h δu) − c(u − h δu)) / 2h for δu = ``field`` (per dof row)."""
    u0 = model.u.x.array.copy()
    out = []
    for sign in (1.0, -1.0):
        model.u.x.array[:] = u0 + sign * h * field.ravel()
        out.append(particle_centroids(model))
    model.u.x.array[:] = u0
    return (out[0] - out[1]) / (2.0 * h)
