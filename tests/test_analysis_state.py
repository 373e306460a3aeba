"""analyse_state on a small compressed packing: consistency with the model's own measurements,
exact identities, figures, and the same numbers under MPI as in serial."""

# isort: off
import hydrogel_dolfinx  # noqa: F401
# isort: on
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from hydrogel_dolfinx.analysis.state import (
    analyse_state,
    facet_vertices,
    junction_node_stretch,
    junction_nodes,
    pressure_by_facet_count,
    summary,
    vertex_stretch,
)
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.plots import maps
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

# the coarse mesh: these tests check the mechanics, not the resolution
CONFIG = PackingConfig(n=2, seed=3, n_omega=1 / 20, surface_spacing=0.1)
PHI = 1.4  # faceted, still with voids: the first state past it has φ ≈ 1.4-1.5
EPS = 1e-4


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    comm = MPI.COMM_WORLD
    base = comm.bcast(str(tmp_path_factory.mktemp("state")) if comm.rank == 0 else None)
    out = Path(base) / "run"
    compress(CONFIG, CompressionControl(target_pressure=None, target_phi=PHI, shear_eps=None),
             out, comm=comm, progress=False)
    return out


@pytest.fixture(scope="module")
def analysed(run_dir):
    model = PackingModel.from_run(run_dir, comm=MPI.COMM_SELF)
    u0, box0 = model.get_state()
    a = analyse_state(model, EPS)
    return model, a, (u0, box0)


def test_state_is_unchanged_and_network_is_consistent(analysed):
    model, a, (u0, box0) = analysed
    u1, box1 = model.get_state()
    assert np.array_equal(u0, u1) and np.array_equal(box0, box1)
    assert model.solver.assemble_residual().norm() <= model.config.atol
    assert a.measurement["phi"] >= PHI and a.measurement["pressure"] > 0
    # each facet has two particles; every facet joins particles that are in contact
    assert len(a.facets) > 0
    assert a.facet_counts.sum() == 2 * len(a.facets)
    contacts = model.contact.contacts()
    assert {f.particles for f in a.facets} <= contacts
    # gathered arrays cover the whole mesh, once
    n_cells = model.mesh.topology.index_map(2).size_global
    assert a.cell_x.shape == (n_cells, 3, 2) and a.cell_pressure.shape == (n_cells,)
    assert a.node_x.shape[0] == model.V.dofmap.index_map.size_global
    assert a.x.shape == a.du.shape == (model.contact.n_nodes, 2)
    # the displayed cells are the current area: the sum of |triangles| is the gel area (P1)
    e1, e2 = a.cell_x[:, 1] - a.cell_x[:, 0], a.cell_x[:, 2] - a.cell_x[:, 0]
    shown = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert shown == pytest.approx(a.measurement["gel_area"], rel=1e-12)
    # each display shift puts the particle's centroid into the cell
    c = a.centroids + a.display_shift
    assert np.all((c >= 0) & (c < a.box))


def test_delaunay_mean_is_the_cell_strain(analysed):
    _, a, _ = analysed
    d = a.delaunay
    # the triangles tile the cell, and the area-weighted gradient is diag(δL / L) = ε D
    assert d["area"].sum() == pytest.approx(np.prod(a.box), rel=1e-12)
    assert d["mean_area"] == pytest.approx(1.0, abs=1e-10)
    G = np.einsum("t,tij->ij", d["area"], d["G"]) / d["area"].sum()
    np.testing.assert_allclose(G, EPS * np.diag([1.0, -1.0]), rtol=0, atol=1e-14)
    assert 0 < d["std"] < 1  # centroids move non-affinely, but not wildly


def test_vertex_stretch_of_exact_motions(analysed):
    model, a, _ = analysed
    rc, D = model.law.rc, np.array([1.0, -1.0])
    assert np.all(np.isfinite(a.stretch_vertex))
    # a rigid translation does not stretch anything
    shift = np.broadcast_to([0.3, -0.2], a.x.shape)
    assert np.abs(vertex_stretch(a.facets, shift, a.box, np.zeros(2), rc)).max() < 1e-14
    # affine motion of every node and the cell: the vertices (means of node positions) move
    # affinely, δV = ε D V, so ε_L^v = ε cos 2θ_v exactly, θ_v the angle of the vertex chord
    du, dbox = EPS * a.x * D, EPS * a.box * D
    affine = vertex_stretch(a.facets, du, a.box, dbox, rc) / EPS
    V, dV = facet_vertices(a.facets, du, a.box, dbox, rc)
    chord = V[:, 1] - V[:, 0]
    np.testing.assert_allclose(dV, EPS * V * D, rtol=0, atol=1e-15 * np.abs(a.box).max())
    theta_v = np.arctan2(chord[:, 1], chord[:, 0])
    np.testing.assert_allclose(affine, np.cos(2 * theta_v), rtol=0, atol=1e-9)


def test_junction_node_stretch_of_exact_motions(analysed):
    model, a, _ = analysed
    rc, D = model.law.rc, np.array([1.0, -1.0])

    def stretch(du, dbox):
        return junction_node_stretch(a.facets, a.x, du, a.owner, a.box, dbox, rc)

    assert np.all(np.isfinite(stretch(a.du, a.dbox)))
    shift = np.broadcast_to([0.3, -0.2], a.x.shape)
    assert np.abs(stretch(shift, np.zeros(2))).max() < 1e-14
    # the node of each vertex is a surface node next to it, moving with it under an affine
    # map, so ε_L = ε cos 2θ of the node chord exactly
    du, dbox = EPS * a.x * D, EPS * a.box * D
    Y, dY = junction_nodes(a.facets, a.x, du, a.owner, a.box, dbox, rc)
    V, _ = facet_vertices(a.facets, du, a.box, dbox, rc)
    assert np.linalg.norm(Y - V, axis=-1).max() < rc
    np.testing.assert_allclose(dY, EPS * Y * D, rtol=0, atol=1e-15 * np.abs(a.box).max())
    chord = Y[:, 1] - Y[:, 0]
    np.testing.assert_allclose(stretch(du, dbox) / EPS,
                               np.cos(2 * np.arctan2(chord[:, 1], chord[:, 0])),
                               rtol=0, atol=1e-9)


def test_particle_pressures_average_to_the_network_pressure(analysed):
    _, a, _ = analysed
    s = summary(a)
    assert s["pressure_particles"] == pytest.approx(a.measurement["pressure"], abs=1e-10)
    assert a.particle_area.sum() == pytest.approx(a.measurement["gel_area"], rel=1e-12)
    groups = pressure_by_facet_count(a)
    assert sum(v[2] for v in groups.values()) == a.n_particles
    # mid-facet / junction means exist for every facet with nodes in the middle third
    fit = a.both_junctions
    assert s["n_fit"] == fit.sum() > 0
    assert np.all(np.isfinite(a.facet_pressure_end))
    assert np.isfinite(s["pressure_mid_over_junction"])
    for key in ("slip_A", "slip_A_ci", "strain_B", "strain_B_ci", "delaunay_std",
                "pressure_small", "pressure_large", "shear_strain_mean"):
        assert np.isfinite(s[key]), key


def test_figures_are_written(analysed, tmp_path):
    _, a, _ = analysed
    group = {"n_omega": a.n_omega, "phi": a.measurement["phi"], "theta": a.theta,
             "omega": a.slip, "eps_L": a.stretch}
    paths = [
        maps.pressure_map(a, tmp_path / "p.png"),
        maps.pressure_maps([a, a], tmp_path / "pp.png", labels=["left", "right"]),
        maps.shear_map(a, tmp_path / "s.png", closeup="auto"),
        maps.slip_map(a, tmp_path / "f.png"),
        maps.facet_angle_figure([group, group | {"n_omega": 1 / 133}], tmp_path / "a.png"),
    ]
    for p in paths:
        assert p.exists() and 10_000 < p.stat().st_size < 2_000_000
    f = maps.vertical_facet(a)
    assert f is not None and a.both_junctions[f]


@pytest.mark.parallel
def test_parallel_analysis_matches_serial(run_dir):
    comm = MPI.COMM_WORLD
    model = PackingModel.from_run(run_dir, comm=comm)
    u0, box0 = model.get_state()
    a = analyse_state(model, EPS)
    assert np.array_equal(model.get_state()[0], u0)
    par = summary(a)
    ref = None
    if comm.rank == 0:
        r = analyse_state(PackingModel.from_run(run_dir, comm=MPI.COMM_SELF), EPS)
        ref = (summary(r), r.slip, r.stretch, r.stretch_vertex, r.particle_pressure,
               r.facet_pressure_mid)
    ref = comm.bcast(ref, root=0)
    assert set(par) == set(ref[0])
    for key, value in ref[0].items():
        assert par[key] == pytest.approx(value, rel=1e-8, abs=1e-8, nan_ok=True), key
    mine_all = (a.slip, a.stretch, a.stretch_vertex, a.particle_pressure, a.facet_pressure_mid)
    for mine, theirs in zip(mine_all, ref[1:], strict=True):
        np.testing.assert_allclose(mine, theirs, rtol=1e-8, atol=1e-8)
    # every rank holds the same gathered data
    assert comm.allreduce(a.cell_pressure.size, MPI.MAX) == a.cell_pressure.size
