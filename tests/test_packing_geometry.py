"""Tests of packing set-up (pure numpy) and dry-disk packing meshes (Gmsh -> DOLFINx).

Every mesh quantity is reduced over MPI, so the tests are valid on any number of ranks.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import dolfinx.fem
import dolfinx.mesh
import gmsh
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from hydrogel_dolfinx.geometry import build_packing_mesh, mesh_statistics, read_msh, write_msh
from hydrogel_dolfinx.packing import Packing, bidisperse_grid, check_separated

J0 = 8.99301
MESHES = Path(__file__).resolve().parents[1] / "meshes"


def _global_tag_set(tags, size_local: int, comm: MPI.Comm) -> set[int]:
    owned = tags.indices < size_local
    local = set(np.unique(tags.values[owned]).tolist())
    return set().union(*comm.allgather(local))


def _regular_polygon_deficit(r: np.ndarray, m: np.ndarray) -> np.ndarray:
    """pi r^2 minus the area of the regular m-gon inscribed in the circle of radius r."""
    return np.pi * r**2 - 0.5 * m * r**2 * np.sin(2.0 * np.pi / m)


# ------------------------------------------------------------------------------ packing


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_species_split(n: int) -> None:
    p = bidisperse_grid(n, seed=3, j0=J0)
    n_particles = n * n
    assert p.n_particles == n_particles
    assert int(np.sum(p.species == 1)) == n_particles // 2
    assert int(np.sum(p.species == 0)) == n_particles - n_particles // 2
    np.testing.assert_allclose(p.radii, np.where(p.species == 1, 1.4, 1.0))
    assert p.stretch == pytest.approx(math.sqrt(J0))
    spacing = 2.0 * math.sqrt(J0) * 1.4 + 0.5
    np.testing.assert_allclose(p.box, [n * spacing, n * spacing])
    assert p.dry_area == pytest.approx(np.pi * np.sum(p.radii**2))
    # Row-major sites k = iy * n + ix at ((ix + 1/2) s, (iy + 1/2) s).
    np.testing.assert_allclose(p.centers[n + 1], [1.5 * spacing, 1.5 * spacing])


def test_seeded_reproducibility() -> None:
    a = bidisperse_grid(4, seed=7, j0=J0, jitter=0.1)
    b = bidisperse_grid(4, seed=7, j0=J0, jitter=0.1)
    for name in ("centers", "radii", "species", "box"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # The species layout does not depend on the jitter.
    np.testing.assert_array_equal(a.species, bidisperse_grid(4, seed=7, j0=J0).species)


def test_different_seeds_differ() -> None:
    a = bidisperse_grid(4, seed=0, j0=J0, jitter=0.1)
    b = bidisperse_grid(4, seed=1, j0=J0, jitter=0.1)
    assert not np.array_equal(a.species, b.species)
    assert not np.allclose(a.centers, b.centers)


def test_swollen_disks_clear() -> None:
    clearance = 0.5
    p = bidisperse_grid(4, seed=2, j0=J0, clearance=clearance)
    check_separated(p.centers, p.swollen_radii, p.box, clearance)
    with pytest.raises(ValueError, match="overlapping particles"):
        check_separated(p.centers, p.swollen_radii, p.box, clearance + 1e-6)
    pj = bidisperse_grid(4, seed=2, j0=J0, clearance=clearance, jitter=clearance / 4)
    check_separated(pj.centers, pj.swollen_radii, pj.box, clearance / 2)
    # Touching disks are accepted with clearance 0 despite round-off.
    p0 = bidisperse_grid(2, seed=0, j0=J0, clearance=0.0)
    check_separated(p0.centers, p0.swollen_radii, p0.box, 0.0)


def test_check_separated_names_overlapping_pair() -> None:
    box = np.array([20.0, 20.0])
    centers = np.array([[2.0, 2.0], [10.0, 10.0], [3.5, 2.0]])
    with pytest.raises(ValueError, match=r"overlapping particles: 0 and 2"):
        check_separated(centers, np.ones(3), box, 0.0)
    # Overlap across the periodic boundary (minimum image).
    centers = np.array([[0.5, 5.0], [10.0, 10.0], [19.5, 5.0]])
    with pytest.raises(ValueError, match=r"overlapping particles: 0 and 2"):
        check_separated(centers, np.ones(3), box, 0.0)
    check_separated(centers, np.full(3, 0.4), box, 0.1)
    # A disk wider than the cell overlaps its own image.
    with pytest.raises(ValueError, match=r"overlapping particles: 1 and 1"):
        check_separated(centers, np.array([1.0, 10.5, 1.0]), box, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n": 1}, "n must be >= 2"),
        ({"j0": 1.0}, "j0"),
        ({"ratio": 0.0}, "ratio"),
        ({"radius_small": -1.0}, "radius_small"),
        ({"clearance": -0.1}, "clearance"),
        ({"jitter": -0.1}, "jitter"),
        ({"jitter": 0.2, "clearance": 0.5}, "jitter"),
    ],
)
def test_parameter_errors(kwargs: dict, match: str) -> None:
    args = {"n": 2, "j0": J0, **kwargs}
    n = args.pop("n")
    with pytest.raises(ValueError, match=match):
        bidisperse_grid(n, **args)


def test_packing_validates_shapes() -> None:
    with pytest.raises(ValueError, match="radii"):
        Packing(np.zeros((2, 2)), np.ones(3), np.zeros(2), np.ones(2), 2.0)
    p = bidisperse_grid(2, j0=J0)
    with pytest.raises(ValueError):
        p.centers[0, 0] = 1.0  # stored read-only


# ------------------------------------------------------------------------------ meshes


@pytest.fixture(scope="module")
def packing2() -> Packing:
    return bidisperse_grid(2, seed=1, j0=J0)


@pytest.fixture(scope="module")
def mesh2(packing2):
    return build_packing_mesh(packing2, surface_spacing=0.1)


def test_mesh_tags_and_groups(packing2, mesh2) -> None:
    comm = mesh2.mesh.comm
    topology = mesh2.mesh.topology
    n = packing2.n_particles
    expected = set(range(1, n + 1))
    assert _global_tag_set(mesh2.cell_tags, topology.index_map(2).size_local, comm) == expected
    assert _global_tag_set(mesh2.facet_tags, topology.index_map(1).size_local, comm) == expected
    for k in range(n):
        assert tuple(mesh2.physical_groups[f"particle_{k}"]) == (2, k + 1)
        assert tuple(mesh2.physical_groups[f"surface_{k}"]) == (1, k + 1)
    assert mesh2.mesh.geometry.dim == 2


def test_disks_are_separate_bodies(packing2, mesh2) -> None:
    # N disjoint triangulated disks: V - E + F = N (Euler characteristic 1 per disk).
    t = mesh2.mesh.topology
    t.create_entities(1)
    chi = t.index_map(0).size_global - t.index_map(1).size_global + t.index_map(2).size_global
    assert chi == packing2.n_particles


def test_nodes_are_dry(packing2, mesh2) -> None:
    # Boundary vertices of particle k lie on its dry circle of radius r_k about centers[k].
    msh = mesh2.mesh
    msh.topology.create_connectivity(1, 0)
    msh.topology.create_connectivity(0, 2)
    f2v = msh.topology.connectivity(1, 0).array.reshape(-1, 2)
    worst = 0.0
    for k in range(packing2.n_particles):
        facets = mesh2.facet_tags.find(k + 1)
        nodes = dolfinx.mesh.entities_to_geometry(msh, 0, f2v[facets].ravel()).ravel()
        dist = np.linalg.norm(msh.geometry.x[nodes, :2] - packing2.centers[k], axis=1)
        if dist.size:
            worst = max(worst, float(np.max(np.abs(dist - packing2.radii[k]))))
    assert msh.comm.allreduce(worst, op=MPI.MAX) < 1e-10


@pytest.mark.parametrize("h", [0.2, 0.1])
def test_area_and_surface_nodes(packing2, h: float) -> None:
    stats = mesh_statistics(build_packing_mesh(packing2, surface_spacing=h), packing2)
    r = packing2.radii
    m = stats["surface_nodes"]
    assert np.all(np.abs(m - 2.0 * np.pi * r / h) <= 2.0)
    for s in (0, 1):
        h_lo, h_hi = stats["surface_spacing_by_species"][s]
        assert 0.9 * h <= h_lo <= h_hi <= 1.1 * h
    # Inscribed polygon with vertices on the circle: the regular m-gon has the smallest
    # deficit; each chord of angle t cuts (r^2/2)(t - sin t) <= r^2 t^3 / 12, so the deficit is
    # at most pi r^2 t_max^2 / 6.
    deficit = np.pi * r**2 - stats["particle_area"]
    theta_max = 2.0 * np.arcsin(stats["surface_spacing_max"] / (2.0 * r))
    assert np.all(deficit >= _regular_polygon_deficit(r, m) - 1e-10)
    assert np.all(deficit <= np.pi * r**2 * theta_max**2 / 6.0 + 1e-10)
    assert stats["min_cell_quality"] > 0.5


def test_second_order_geometry(packing2) -> None:
    stats = mesh_statistics(build_packing_mesh(packing2, surface_spacing=0.2, order=2))
    r = packing2.radii
    err = np.abs(stats["particle_area"] - np.pi * r**2)
    assert np.all(err < 1e-2 * _regular_polygon_deficit(r, stats["surface_nodes"]))
    assert stats["num_nodes"] > stats["num_vertices"]


def test_grading_reduces_cells(packing2) -> None:
    graded = mesh_statistics(build_packing_mesh(packing2, surface_spacing=0.1))
    uniform = mesh_statistics(
        build_packing_mesh(packing2, surface_spacing=0.1, interior_spacing=0.1)
    )
    np.testing.assert_array_equal(graded["surface_nodes"], uniform["surface_nodes"])
    assert uniform["num_cells"] >= 2 * graded["num_cells"]


def test_mesh_reproducible(packing2, mesh2) -> None:
    again = build_packing_mesh(packing2, surface_spacing=0.1)
    comm = mesh2.mesh.comm

    def fingerprint(md) -> np.ndarray:
        # Owned nodes, by their input (Gmsh) index: independent of the partition.
        g = md.mesh.geometry
        n_owned = g.index_map().size_local
        x = g.x[:n_owned, :2]
        idx = g.input_global_indices[:n_owned].astype(np.float64)
        local = np.array([n_owned, np.sum(idx * x[:, 0]), np.sum(idx * x[:, 1])])
        return comm.allreduce(local, op=MPI.SUM)

    np.testing.assert_allclose(fingerprint(again), fingerprint(mesh2), rtol=1e-13)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"surface_spacing": 0.0}, "surface_spacing"),
        ({"surface_spacing": 0.2, "interior_spacing": 0.1}, "interior_spacing"),
        ({"surface_spacing": 0.2, "order": 3}, "order"),
    ],
)
def test_mesh_parameter_errors(packing2, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        build_packing_mesh(packing2, **kwargs)


def test_existing_gmsh_session_is_kept(packing2) -> None:
    comm = MPI.COMM_SELF
    if gmsh.isInitialized():
        pytest.skip("a Gmsh session is already open in this process")
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMax", 7.0)
        gmsh.model.add("caller_model")
        gmsh.option.setNumber("Mesh.Algorithm", 5)
        md = build_packing_mesh(packing2, surface_spacing=0.2, comm=comm)
        assert gmsh.isInitialized()
        assert gmsh.model.getCurrent() == "caller_model"
        assert gmsh.option.getNumber("Mesh.Algorithm") == 5
        assert gmsh.option.getNumber("Mesh.MeshSizeMax") == 7.0
        assert gmsh.option.getNumber("General.Terminal") == 0
        assert md.mesh.topology.index_map(2).size_global > 0
    finally:
        gmsh.finalize()


def test_write_read_roundtrip(packing2, tmp_path: Path) -> None:
    comm = MPI.COMM_SELF  # tmp_path differs per rank
    path = write_msh(packing2, tmp_path / "p.msh", surface_spacing=0.2, comm=comm)
    read = mesh_statistics(read_msh(path, comm))
    built = mesh_statistics(build_packing_mesh(packing2, surface_spacing=0.2, comm=comm))
    assert read["num_cells"] == built["num_cells"]
    np.testing.assert_array_equal(read["surface_nodes"], built["surface_nodes"])
    np.testing.assert_allclose(read["particle_area"], built["particle_area"], rtol=1e-12)


@pytest.mark.parametrize("name", ["packing_n2_seed1", "packing_n2_seed1_p2", "packing_n3_seed2"])
def test_reference_meshes(name: str) -> None:
    meta = json.loads((MESHES / f"{name}.json").read_text())
    p = bidisperse_grid(**meta["packing"])
    np.testing.assert_allclose(p.centers, meta["centers"], rtol=1e-14)
    np.testing.assert_array_equal(p.species, meta["species"])
    md = read_msh(MESHES / f"{name}.msh", MPI.COMM_WORLD)
    stats = mesh_statistics(md, p)
    n = p.n_particles
    comm = md.mesh.comm
    size_local = md.mesh.topology.index_map(2).size_local
    assert _global_tag_set(md.cell_tags, size_local, comm) == set(range(1, n + 1))
    h = meta["mesh"]["surface_spacing"]
    assert np.all(np.abs(stats["surface_nodes"] - 2.0 * np.pi * p.radii / h) <= 2.0)
    np.testing.assert_allclose(stats["particle_area"], np.pi * p.radii**2, rtol=2e-2)
    if meta["gmsh_version"] == gmsh.__version__:
        fresh = mesh_statistics(build_packing_mesh(p, **meta["mesh"]))
        assert fresh["num_cells"] == stats["num_cells"]
        assert fresh["num_nodes"] == stats["num_nodes"]


@pytest.mark.parallel
def test_parallel_matches_serial() -> None:
    p = bidisperse_grid(2, seed=4, j0=J0, jitter=0.05)
    world = build_packing_mesh(p, surface_spacing=0.15, comm=MPI.COMM_WORLD)
    serial = build_packing_mesh(p, surface_spacing=0.15, comm=MPI.COMM_SELF)
    sets = []
    for md in (world, serial):
        size_local = md.mesh.topology.index_map(2).size_local
        sets.append(_global_tag_set(md.cell_tags, size_local, md.mesh.comm))
    assert sets[0] == sets[1] == {1, 2, 3, 4}
    s_world, s_serial = mesh_statistics(world, p), mesh_statistics(serial, p)
    assert s_world["num_cells"] == s_serial["num_cells"]
    assert s_world["num_vertices"] == s_serial["num_vertices"]
    np.testing.assert_array_equal(s_world["surface_nodes"], s_serial["surface_nodes"])
    np.testing.assert_allclose(s_world["particle_area"], s_serial["particle_area"], rtol=1e-12)
    assert np.sum(s_world["particle_area"]) == pytest.approx(np.sum(s_serial["particle_area"]))
    # Independent total area: assemble 1 dx over the distributed mesh, reduce over ranks.
    totals = []
    for md in (world, serial):
        form = dolfinx.fem.form(1.0 * ufl.dx(domain=md.mesh))
        local = dolfinx.fem.assemble_scalar(form)
        totals.append(md.mesh.comm.allreduce(local, op=MPI.SUM))
    assert totals[0] == pytest.approx(totals[1], rel=1e-12)
    assert totals[0] == pytest.approx(np.sum(s_serial["particle_area"]), rel=1e-12)
