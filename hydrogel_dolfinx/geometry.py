"""Gmsh meshes of dry hydrogel-disk packings and their conversion to DOLFINx.

Every particle ``k`` of a :class:`~hydrogel_dolfinx.packing.Packing` is meshed as a separate
Gmsh disk surface of its DRY radius ``r_k`` centred at ``centers[k]`` (no boolean fusion, no
shared nodes, no cutting at the periodic cell boundary). Tags (1-based, per dimension):

* cells of particle ``k``: physical group ``(2, k + 1)`` named ``particle_{k}``;
* boundary facets (the circle) of particle ``k``: physical group ``(1, k + 1)`` named
  ``surface_{k}``.

In DOLFINx these become ``mesh_data.cell_tags`` / ``mesh_data.facet_tags`` with values
``k + 1``. A core–shell particle (``cores[k]`` = dry core radius) is the same disk with the
concentric core circle embedded in its mesh (both regions keep the tag ``k + 1``; the core
circle is not a surface), so the core cells are exactly those whose vertices all lie within
the core radius (:func:`core_cells`).

Element size is graded with the distance ``d`` to the boundary circles::

    h(d) = surface_spacing                                      for d <= d0,
    h(d) = surface_spacing + grading * (d - d0)  (capped at interior_spacing),

with ``d0 = surface_spacing / 2``, so a circle of radius ``r_k`` carries about
``2 pi r_k / surface_spacing`` nodes.
"""

from __future__ import annotations

import contextlib
import itertools
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import basix
import dolfinx.io.gmsh
import gmsh
import numpy as np
import numpy.typing as npt
from mpi4py import MPI

from hydrogel_dolfinx.packing import Packing

__all__ = [
    "build_packing_mesh", "core_cells", "mesh_statistics", "particle_cells",
    "particle_surface", "read_msh", "write_msh",
]

MeshData = dolfinx.io.gmsh.MeshData

# Frontal-Delaunay, single-threaded: reproducible meshes for a given Gmsh version.
_MESH_ALGORITHM_FRONTAL_DELAUNAY = 6
_DEFAULT_GRADING = 0.3
_model_counter = itertools.count()


def _validate_spacing(
    packing: Packing,
    surface_spacing: float,
    interior_spacing: float | None,
    order: int,
    grading: float,
) -> float:
    """Check mesh parameters and return the effective interior spacing."""
    if not surface_spacing > 0.0:
        raise ValueError(f"surface_spacing must be > 0, got {surface_spacing}")
    r_min = float(np.min(packing.radii))
    if surface_spacing > r_min:
        raise ValueError(
            f"surface_spacing must be <= the smallest dry radius {r_min:.6g}, got {surface_spacing}"
        )
    if interior_spacing is None:
        interior_spacing = max(min(0.5 * r_min, 6.0 * surface_spacing), surface_spacing)
    if not interior_spacing >= surface_spacing:
        raise ValueError(
            f"interior_spacing must be >= surface_spacing = {surface_spacing}, got "
            f"{interior_spacing}"
        )
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, got {order}")
    if not grading > 0.0:
        raise ValueError(f"grading must be > 0, got {grading}")
    return float(interior_spacing)


def _validate_cores(packing: Packing, cores, surface_spacing: float) -> dict[int, float]:
    cores = {int(k): float(r) for k, r in (cores or {}).items()}
    for k, r in cores.items():
        if not 0 <= k < packing.n_particles:
            raise ValueError(f"cores: particle {k} is not in [0, {packing.n_particles - 1}]")
        if not 0.0 < r <= packing.radii[k] - 2.0 * surface_spacing:
            raise ValueError(
                f"cores: core radius {r:g} of particle {k} must be > 0 and leave a shell of "
                f"two surface spacings inside its dry radius {packing.radii[k]:g}")
    return cores


def particle_cells(mesh_data: MeshData, k: int) -> np.ndarray:
    """Local cells of particle ``k`` (physical group ``particle_{k}``)."""
    return mesh_data.cell_tags.find(mesh_data.physical_groups[f"particle_{k}"].tag)


def particle_surface(mesh_data: MeshData, k: int) -> np.ndarray:
    """Local boundary facets of particle ``k`` (physical group ``surface_{k}``)."""
    return mesh_data.facet_tags.find(mesh_data.physical_groups[f"surface_{k}"].tag)


def core_cells(mesh_data: MeshData, packing: Packing, cores: dict[int, float]) -> np.ndarray:
    """Local cells (owned and ghost) inside the cores: all vertices within the core radius
    (exact, as the core circle is a line of the mesh; the relative tolerance covers the
    rounding of the vertices placed on it)."""
    x = mesh_data.mesh.geometry.x[:, :2]
    dofs = mesh_data.mesh.geometry.dofmaps[0][:, :3]  # the vertices of the triangles
    found = []
    for k, r in cores.items():
        cells = particle_cells(mesh_data, k)
        dist = np.linalg.norm(x[dofs[cells]] - packing.centers[k], axis=2)
        found.append(cells[np.all(dist <= r * (1.0 + 1e-9), axis=1)])
    return np.sort(np.concatenate(found)) if found else np.zeros(0, dtype=np.int32)


@contextlib.contextmanager
def _gmsh_model(options: dict[str, float]) -> Iterator[None]:
    """Fresh current Gmsh model with ``options`` set; restores the previous Gmsh state.

    If Gmsh is not initialised it is initialised here and finalised on exit. Otherwise the
    caller's session is kept: a temporary model is added and removed, the previously current
    model is reselected and the changed options are restored.
    """
    options = {"General.Terminal": 0, **options}
    owns_session = not gmsh.isInitialized()
    previous_model: str | None = None
    saved: dict[str, float] = {}
    if owns_session:
        # No user config files (reproducibility); keep Python's SIGINT handler.
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    else:
        with contextlib.suppress(Exception):
            previous_model = gmsh.model.getCurrent()
        saved = {name: gmsh.option.getNumber(name) for name in options}
    try:
        for name, value in options.items():
            gmsh.option.setNumber(name, value)
        gmsh.model.add(f"hydrogel_packing_{next(_model_counter)}")
        yield
    finally:
        if owns_session:
            gmsh.finalize()
        else:
            gmsh.model.remove()
            for name, value in saved.items():
                gmsh.option.setNumber(name, value)
            if previous_model:
                with contextlib.suppress(Exception):
                    gmsh.model.setCurrent(previous_model)


def _mesh_options(interior_spacing: float) -> dict[str, float]:
    return {
        "General.NumThreads": 1,
        "Mesh.MaxNumThreads1D": 1,
        "Mesh.MaxNumThreads2D": 1,
        "Mesh.Algorithm": _MESH_ALGORITHM_FRONTAL_DELAUNAY,
        # Sizes come only from the background field.
        "Mesh.MeshSizeExtendFromBoundary": 0,
        "Mesh.MeshSizeFromPoints": 0,
        "Mesh.MeshSizeFromCurvature": 0,
        "Mesh.MeshSizeMax": interior_spacing,
    }


def _generate_packing_model(
    packing: Packing,
    surface_spacing: float,
    interior_spacing: float,
    order: int,
    grading: float,
    cores: dict[int, float] | None = None,
) -> None:
    """Create the disk geometry, physical groups and mesh in the current Gmsh model."""
    occ = gmsh.model.occ
    cores = cores or {}
    surfaces: list[list[int]] = []
    for k, (c, r) in enumerate(zip(packing.centers, packing.radii, strict=True)):
        disk = occ.addDisk(float(c[0]), float(c[1]), 0.0, float(r), float(r))
        if k in cores:  # core disk + annulus sharing the core circle (conforming mesh)
            core = occ.addDisk(float(c[0]), float(c[1]), 0.0, cores[k], cores[k])
            pieces, _ = occ.fragment([(2, disk)], [(2, core)])
            surfaces.append([tag for dim, tag in pieces if dim == 2])
        else:
            surfaces.append([disk])
    occ.synchronize()

    curves: list[int] = []
    for k, parts in enumerate(surfaces):
        # the outer circle only: the core circle is interior to the union of the parts
        boundary = gmsh.model.getBoundary([(2, t) for t in parts], combined=True,
                                          oriented=False)
        if len(boundary) != 1:
            raise RuntimeError(f"disk {k} has {len(boundary)} boundary curves, expected 1")
        curves.append(int(boundary[0][1]))
        gmsh.model.addPhysicalGroup(2, parts, tag=k + 1, name=f"particle_{k}")
    for k, curve in enumerate(curves):
        gmsh.model.addPhysicalGroup(1, [curve], tag=k + 1, name=f"surface_{k}")

    field = gmsh.model.mesh.field
    distance = field.add("Distance")
    field.setNumbers(distance, "CurvesList", curves)
    # The distance is measured to sample points on the curves: sample at h/4 so that the
    # size on and right next to the circle is not inflated by the sampling error.
    r_max = float(np.max(packing.radii))
    field.setNumber(distance, "Sampling", math.ceil(4.0 * 2.0 * math.pi * r_max / surface_spacing))
    threshold = field.add("Threshold")
    dist_min = 0.5 * surface_spacing
    field.setNumber(threshold, "InField", distance)
    field.setNumber(threshold, "SizeMin", surface_spacing)
    field.setNumber(threshold, "SizeMax", interior_spacing)
    field.setNumber(threshold, "DistMin", dist_min)
    field.setNumber(threshold, "DistMax", dist_min + (interior_spacing - surface_spacing) / grading)
    field.setAsBackgroundMesh(threshold)

    gmsh.model.mesh.generate(2)
    if order == 2:
        # Mid-edge nodes of boundary edges are placed on the exact circle.
        gmsh.model.mesh.setOrder(2)


def build_packing_mesh(
    packing: Packing,
    *,
    surface_spacing: float,
    interior_spacing: float | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
    rank: int = 0,
    order: int = 1,
    grading: float = _DEFAULT_GRADING,
    cores: dict[int, float] | None = None,
) -> MeshData:
    """Mesh the dry disks of ``packing`` with Gmsh on ``rank`` and distribute over ``comm``.

    Args:
        packing: the packing; disk ``k`` has dry radius ``radii[k]`` about ``centers[k]``.
        surface_spacing: element size ``h`` on the boundary circles (``0 < h <= min r_k``).
        interior_spacing: element size far from the boundary, ``>= surface_spacing``.
            Default ``min(0.5 min_k r_k, 6 h)``.
        comm: communicator of the resulting mesh.
        rank: rank of ``comm`` on which Gmsh runs (all ranks must call this function).
        order: geometry order of the triangles, 1 or 2 (order 2 puts edge nodes on circles).
        grading: growth rate ``dh/dd`` of the element size with distance from the boundary.
        cores: ``{k: dry core radius}`` of the core–shell particles (``0 < radius < r_k``).

    Returns:
        ``dolfinx.io.gmsh.MeshData`` with ``mesh`` (gdim 2), ``cell_tags`` (values ``k+1``),
        ``facet_tags`` (values ``k+1`` on the circle of particle ``k``), ``physical_groups``.
    """
    interior = _validate_spacing(packing, surface_spacing, interior_spacing, order, grading)
    cores = _validate_cores(packing, cores, surface_spacing)
    if comm.rank == rank:
        with _gmsh_model(_mesh_options(interior)):
            _generate_packing_model(packing, surface_spacing, interior, order, grading, cores)
            return dolfinx.io.gmsh.model_to_mesh(gmsh.model, comm, rank, gdim=2)
    return dolfinx.io.gmsh.model_to_mesh(None, comm, rank, gdim=2)


def write_msh(
    packing: Packing,
    path: str | Path,
    *,
    surface_spacing: float,
    interior_spacing: float | None = None,
    order: int = 1,
    grading: float = _DEFAULT_GRADING,
    comm: MPI.Comm = MPI.COMM_WORLD,
    rank: int = 0,
) -> Path:
    """Mesh ``packing`` as in :func:`build_packing_mesh` and write an MSH 4.1 (ASCII) file.

    Only rank ``rank`` of ``comm`` writes; all ranks return the path after a barrier.
    Only elements of the physical groups (``particle_k``, ``surface_k``) are saved.
    """
    interior = _validate_spacing(packing, surface_spacing, interior_spacing, order, grading)
    path = Path(path)
    if comm.rank == rank:
        options = _mesh_options(interior)
        options.update({"Mesh.MshFileVersion": 4.1, "Mesh.Binary": 0, "Mesh.SaveAll": 0})
        with _gmsh_model(options):
            _generate_packing_model(packing, surface_spacing, interior, order, grading)
            path.parent.mkdir(parents=True, exist_ok=True)
            gmsh.write(str(path))
    comm.barrier()
    return path


def read_msh(path: str | Path, comm: MPI.Comm = MPI.COMM_WORLD, rank: int = 0) -> MeshData:
    """Read a packing ``.msh`` file (e.g. from :func:`write_msh`) as a 2D DOLFINx mesh.

    Uses ``dolfinx.io.gmsh.read_from_msh`` when Gmsh is not initialised. That function
    initialises and finalises Gmsh itself, so inside an existing Gmsh session the file is
    merged into a temporary model instead, leaving the caller's session intact.
    """
    path = Path(path)
    already_initialised = comm.bcast(gmsh.isInitialized() if comm.rank == rank else None, rank)
    if not already_initialised:
        return dolfinx.io.gmsh.read_from_msh(path, comm, rank, gdim=2)
    if comm.rank == rank:
        with _gmsh_model({}):
            gmsh.merge(str(path))
            return dolfinx.io.gmsh.model_to_mesh(gmsh.model, comm, rank, gdim=2)
    return dolfinx.io.gmsh.model_to_mesh(None, comm, rank, gdim=2)


def _allreduce(comm: MPI.Comm, a: npt.NDArray, op: MPI.Op) -> npt.NDArray:
    """Element-wise buffer reduction of a numpy array (the pickle path cannot MIN arrays)."""
    a = np.ascontiguousarray(a)
    out = np.empty_like(a)
    comm.Allreduce(a, out, op=op)
    return out


def _cell_areas(mesh) -> tuple[np.ndarray, np.ndarray]:
    """Area of every owned cell by quadrature of det of the coordinate map (exact for the
    curved edges of order 2), and the cells' node coordinates (cells, nodes, 2)."""
    geometry = mesh.geometry
    cmap = geometry.cmaps[0]
    element = basix.create_element(basix.ElementFamily.P, basix.CellType.triangle,
                                   cmap.degree, basix.LagrangeVariant(cmap.variant))
    points, weights = basix.make_quadrature(basix.CellType.triangle, max(2 * cmap.degree - 2, 1))
    dphi = element.tabulate(1, points)[1:3, :, :, 0]  # (2, q, ndofs)
    n_cells = mesh.topology.index_map(mesh.topology.dim).size_local
    xc = geometry.x[:, :2][geometry.dofmaps[0][:n_cells]]  # (cells, ndofs, 2)
    jac = np.einsum("dqa,cai->cqid", dphi, xc)  # J[c, q, i, d] = dx_i / dX_d
    det = jac[..., 0, 0] * jac[..., 1, 1] - jac[..., 0, 1] * jac[..., 1, 0]
    return np.abs(det) @ weights, xc


def _min_quality(xc: np.ndarray) -> float:
    """Smallest 4√3 A / Σ l² of the straight vertex triangles (the first three nodes)."""
    if xc.shape[0] == 0:
        return np.inf
    v = xc[:, :3, :]
    e2 = sum(np.sum((v[:, i] - v[:, (i + 1) % 3]) ** 2, axis=1) for i in range(3))
    lin_area = 0.5 * np.abs(
        (v[:, 1, 0] - v[:, 0, 0]) * (v[:, 2, 1] - v[:, 0, 1])
        - (v[:, 2, 0] - v[:, 0, 0]) * (v[:, 1, 1] - v[:, 0, 1])
    )
    return float(np.min(4.0 * np.sqrt(3.0) * lin_area / e2))


def _surface_spacings(mesh_data: MeshData, n_particles: int):
    """Per particle: boundary facet count, shortest and longest boundary facet (global)."""
    mesh = mesh_data.mesh
    fdim = mesh.topology.dim - 1
    n_facets_local = mesh.topology.index_map(fdim).size_local
    x = mesh.geometry.x[:, :2]
    count = np.zeros(n_particles, dtype=np.int64)
    h_min = np.full(n_particles, np.inf)
    h_max = np.full(n_particles, -np.inf)
    for k in range(n_particles):
        facets = particle_surface(mesh_data, k)
        facets = facets[facets < n_facets_local]
        if facets.size == 0:
            continue
        # facets of triangles are intervals: exactly two vertices each
        verts = mesh.topology.connectivity(fdim, 0).array.reshape(-1, 2)[facets]
        nodes = dolfinx.mesh.entities_to_geometry(mesh, 0, verts.ravel()).reshape(-1, 2)
        lengths = np.linalg.norm(x[nodes[:, 0]] - x[nodes[:, 1]], axis=1)
        count[k], h_min[k], h_max[k] = facets.size, lengths.min(), lengths.max()
    comm = mesh.comm
    return (_allreduce(comm, count, MPI.SUM), _allreduce(comm, h_min, MPI.MIN),
            _allreduce(comm, h_max, MPI.MAX))


def mesh_statistics(mesh_data: MeshData, packing: Packing | None = None) -> dict[str, Any]:
    """Global (MPI-reduced) statistics of a packing mesh.

    Keys:
        ``num_particles``: N (the physical groups named ``particle_{k}``).
        ``num_cells``, ``num_vertices``, ``num_nodes``: global counts (nodes = geometry nodes,
        equal to vertices for order 1).
        ``surface_nodes``: ``(N,)`` int, number of boundary vertices of each particle (= its
        number of boundary facets, since each boundary is one closed loop).
        ``surface_spacing_min`` / ``surface_spacing_max``: ``(N,)`` extreme boundary facet
        lengths per particle (vertex-to-vertex chord).
        ``surface_spacing_by_species`` (only with ``packing``): ``{species: (min, max)}``.
        ``particle_area``: ``(N,)`` mesh area of each particle, ``int det(dx/dX) dX`` with the
        exact geometry map (curved edges included for order 2).
        ``min_cell_quality``: ``min 4 sqrt(3) A / (l1^2 + l2^2 + l3^2)`` over the straight
        vertex triangles (1 for equilateral, 0 for degenerate).
    """
    mesh = mesh_data.mesh
    comm = mesh.comm
    topology = mesh.topology
    tdim = topology.dim
    n_particles = sum(1 for name in mesh_data.physical_groups if name.startswith("particle_"))
    for dim in (tdim - 1, 0):
        topology.create_connectivity(dim, tdim)
    topology.create_connectivity(tdim - 1, 0)
    cell_area, xc = _cell_areas(mesh)
    area = np.zeros(n_particles)
    n_cells_local = topology.index_map(tdim).size_local
    for k in range(n_particles):
        cells = particle_cells(mesh_data, k)
        area[k] = cell_area[cells[cells < n_cells_local]].sum()
    area = _allreduce(comm, area, MPI.SUM)
    min_quality = comm.allreduce(_min_quality(xc), op=MPI.MIN)
    surface_nodes, h_min, h_max = _surface_spacings(mesh_data, n_particles)

    stats: dict[str, Any] = {
        "num_particles": n_particles,
        "num_cells": topology.index_map(tdim).size_global,
        "num_vertices": topology.index_map(0).size_global,
        "num_nodes": mesh.geometry.index_map().size_global,
        "surface_nodes": surface_nodes,
        "surface_spacing_min": h_min,
        "surface_spacing_max": h_max,
        "particle_area": area,
        "min_cell_quality": min_quality,
    }
    if packing is not None:
        if packing.n_particles != n_particles:
            raise ValueError(
                f"packing has {packing.n_particles} particles but the mesh has {n_particles}"
            )
        stats["surface_spacing_by_species"] = {
            int(s): (
                float(np.min(h_min[packing.species == s])),
                float(np.max(h_max[packing.species == s])),
            )
            for s in np.unique(packing.species)
        }
    return stats
