"""Core–shell particles: a concentric core of another NΩ embedded in the particle mesh."""

from __future__ import annotations

import json

import dolfinx.mesh
import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI

from hydrogel_dolfinx.cli import main
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.geometry import build_packing_mesh, core_cells, mesh_statistics
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.monolith import free_swelling_ratio
from hydrogel_dolfinx.packing import bidisperse_grid

J0 = free_swelling_ratio(1 / 133)


@pytest.mark.parallel
def test_core_circle_is_a_mesh_line_and_the_outer_circle_the_only_surface():
    packing = bidisperse_grid(2, seed=1, j0=J0)
    cores = {0: 0.5 * packing.radii[0], 3: 0.6 * packing.radii[3]}
    plain = build_packing_mesh(packing, surface_spacing=0.1)
    data = build_packing_mesh(packing, surface_spacing=0.1, cores=cores)
    with_cores, without = mesh_statistics(data, packing), mesh_statistics(plain, packing)
    # the core circle is no surface: same surface nodes, same particle tags
    assert np.array_equal(with_cores["surface_nodes"], without["surface_nodes"])
    assert np.allclose(with_cores["particle_area"], without["particle_area"], rtol=1e-3)
    mesh = data.mesh
    comm = mesh.comm
    core = core_cells(data, packing, cores)
    # the interface between core and shell cells lies on the core circles (to round-off):
    # the circle is a line of the mesh and the vertex test classifies every cell exactly
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    mesh.topology.create_connectivity(tdim - 1, 0)
    n_cells = mesh.topology.index_map(tdim).size_local + mesh.topology.index_map(tdim).num_ghosts
    in_core = np.zeros(n_cells, dtype=bool)
    in_core[core] = True
    f2c = mesh.topology.connectivity(tdim - 1, tdim)
    f2v = mesh.topology.connectivity(tdim - 1, 0).array.reshape(-1, 2)
    x = mesh.geometry.x[:, :2]
    owner = np.zeros(n_cells, dtype=int)
    for k in range(packing.n_particles):
        owner[data.cell_tags.find(k + 1)] = k
    worst, interface = 0.0, 0
    for f in range(mesh.topology.index_map(tdim - 1).size_local):
        cells = f2c.links(f)
        if len(cells) == 2 and in_core[cells[0]] != in_core[cells[1]]:
            k = owner[cells[0]]
            nodes = dolfinx.mesh.entities_to_geometry(mesh, 0, f2v[f])
            r = np.linalg.norm(x[nodes.ravel()] - packing.centers[k], axis=1)
            worst = max(worst, float(np.max(np.abs(r - cores[k]))))
            interface += 1
    assert comm.allreduce(worst, MPI.MAX) < 1e-10
    assert comm.allreduce(interface, MPI.SUM) > 20
    # the core cells fill the inscribed polygon of each core circle
    dx = ufl.Measure("dx", domain=mesh)
    Q = fem.functionspace(mesh, ("DG", 0))
    for k, r in cores.items():
        indicator = fem.Function(Q)
        cells = core[owner[core] == k]
        indicator.x.array[Q.dofmap.list[cells, 0]] = 1.0
        area = comm.allreduce(fem.assemble_scalar(fem.form(indicator * dx)), MPI.SUM)
        chord = 0.5 * packing.radii.min()  # the default interior spacing bounds the edges
        theta = 2.0 * np.arcsin(min(1.0, 1.1 * chord / (2.0 * r)))
        assert 0.0 <= np.pi * r**2 - area <= np.pi * r**2 * theta**2 / 6.0


@pytest.mark.parallel
def test_free_core_shell_particle_is_stress_free_between_its_two_materials():
    # a free body carries zero mean stress (∫σ = boundary traction moments = 0); the dense
    # core holds the shell back and the shell pulls the core open, so the particle's area
    # lies between the two free-swollen areas and each material's mean J between the J0s
    shell, core_n = 1 / 754, 1 / 20
    config = PackingConfig(n=2, n_omega=shell, core_particles=(0,), core_radius=0.5,
                           core_n_omega=core_n, clearance=20.0)
    model = PackingModel(config, MPI.COMM_WORLD)
    result = model.equilibrate()
    assert result.converged and result.reason > 0
    m = model.observables()
    assert m["n_contacts"] == 0
    assert abs(m["pressure"]) < 1e-8 and abs(m["sigma_xy"]) < 1e-8
    mesh, comm = model.mesh, model.comm
    J = ufl.det(ufl.Identity(2) + ufl.grad(model.u))
    Q = fem.functionspace(mesh, ("DG", 0))
    tags = model.mesh_data.cell_tags
    core = core_cells(model.mesh_data, model.packing, model.cores)

    def mean_J(cells):
        w = fem.Function(Q)
        w.x.array[Q.dofmap.list[cells, 0]] = 1.0
        dx = ufl.dx(domain=mesh)
        a = comm.allreduce(fem.assemble_scalar(fem.form(w * J * dx)), MPI.SUM)
        return a / comm.allreduce(fem.assemble_scalar(fem.form(w * dx)), MPI.SUM)

    j_core, j_shell = free_swelling_ratio(core_n), free_swelling_ratio(shell)
    particle0 = tags.find(1)
    shell0 = np.setdiff1d(particle0, core)
    assert j_core < mean_J(core) < j_shell
    assert j_core < mean_J(shell0) < j_shell
    assert j_core < mean_J(particle0) < j_shell
    assert mean_J(core) < mean_J(shell0)
    # the other particles are plain shell material: free swelling to J0 exactly
    assert mean_J(tags.find(2)) == pytest.approx(j_shell, rel=1e-8)
    assert model.statistics()["core_cells"] == comm.allreduce(
        int(np.sum(core < mesh.topology.index_map(2).size_local)), MPI.SUM)


def test_core_options_are_validated_and_round_trip(capsys):
    with pytest.raises(ValueError, match="core_particles"):
        PackingConfig(n=2, core_particles=(4,))
    with pytest.raises(ValueError, match="core_particles"):
        PackingConfig(n=2, core_particles=(1, 1))
    with pytest.raises(ValueError, match="core_radius"):
        PackingConfig(n=2, core_particles=(0,), core_radius=0.9)
    with pytest.raises(ValueError, match="core_n_omega"):
        PackingConfig(n=2, core_particles=(0,), core_n_omega=0.0)
    with pytest.raises(SystemExit) as exit_:
        main(["compress", "--n", "2", "--core-particles", "0,9", "--out", "unused"])
    assert exit_.value.code == 2
    assert "--core-particles: core_particles must be distinct" in capsys.readouterr().err
    # runs saved before core–shell particles existed have no core fields: they load with the
    # defaults, i.e. without cores (resume)
    old = {k: v for k, v in PackingConfig(n=2).as_dict().items() if not k.startswith("core")}
    assert PackingConfig.from_dict(old) == PackingConfig(n=2)
    config = PackingConfig(n=2, core_particles=[0, 3], core_radius=0.4)
    again = PackingConfig.from_dict(json.loads(json.dumps(config.as_dict())))
    assert again == config and again.core_particles == (0, 3)
