"""Time series of local fields on the current configuration, for ParaView and PyVista.

:class:`FieldWriter` writes, per call of :meth:`FieldWriter.write`, the mesh at the current
positions ``x = X + u`` with DG0 fields as cell data and vector fields as vertex data. For
display each particle is translated by the lattice vector ``−⌊c_k / L⌋ L`` (componentwise,
``c_k`` its centroid, ``L`` the cell) that brings its centroid into ``[0, Lx) × [0, Ly)``.
That happens on a copy of the mesh (:func:`dolfinx.mesh.create_submesh` of all cells, which
owns its geometry), never on the model's mesh, whose geometry is the dry reference the
solver works on. Vector fields are written at the vertices (P1); for P2 these are the vertex
dofs, the edge dofs are not shown.

Format, chosen by the suffix of ``path``:

* ``.pvd``: DOLFINx's ``VTKFile``: a ``.pvd`` index, per step a ``.pvtu`` with one ASCII
  ``.vtu`` piece per rank. The index is rewritten (atomically) after every step, so a run
  killed mid-series still leaves a readable series of the steps it wrote. Read by ParaView,
  PyVista and :func:`read_back` (meshio 5.3 rejects DOLFINx's VTU version 2.2).
* ``.bp``: DOLFINx's ``VTXWriter`` (ADIOS2, mesh rewritten at every step, DG0 as cell data
  next to P1 point data). Compact and read by ParaView, but the VTK wheels behind PyVista and
  meshio have no ADIOS2 reader, so :func:`read_back` cannot check it.

DOLFINx's ``XDMFFile`` is not offered: its functions point at one fixed mesh grid (a moving
mesh needs a new grid per step), VTK's XDMF reader crashes on DOLFINx's files and meshio
reads only single-grid XDMF.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from dolfinx import fem, io
from dolfinx.mesh import create_submesh

from hydrogel_dolfinx.analysis.fields import particle_centroids

__all__ = ["FieldWriter", "read_back"]


def _vertex_dofs(V: fem.FunctionSpace) -> np.ndarray:
    """Dof block of each geometry node of a P1-geometry mesh (basix numbers vertex dofs
    first, in the order of the geometry dofmap)."""
    mesh = V.mesh
    nodes = mesh.geometry.dofmaps[0]
    out = np.full(mesh.geometry.x.shape[0], -1, dtype=np.int64)
    out[nodes] = V.dofmap.list[:, : nodes.shape[1]]
    return out


class FieldWriter:
    """``with FieldWriter(path, model) as w: w.write(t, fields)``; ``fields`` maps names to
    DG0 scalar or vector Lagrange functions on ``model.mesh`` (e.g.
    :func:`~hydrogel_dolfinx.fields.local_fields`), the same names at every step."""

    def __init__(self, path, model):
        mesh = model.mesh
        if mesh.geometry.cmaps[0].degree != 1:
            raise ValueError("FieldWriter needs an affine (P1) geometry")
        self.path = Path(path)
        if self.path.suffix not in (".pvd", ".bp"):
            raise ValueError(f"unknown output format {self.path.suffix!r}: use .pvd or .bp")
        self.model = model
        self.comm = mesh.comm
        tdim = mesh.topology.dim
        imap = mesh.topology.index_map(tdim)
        cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
        self.mesh, cell_map, _, node_map = create_submesh(mesh, tdim, cells)
        # display cell i is model cell _parent_cell[i], display node j model node node_map[j]
        sub_cells = np.arange(self.mesh.topology.index_map(tdim).size_local
                              + self.mesh.topology.index_map(tdim).num_ghosts, dtype=np.int32)
        self._parent_cell = np.asarray(cell_map.sub_topology_to_topology(sub_cells, False))
        self._node_map = node_map
        self._node_dof = _vertex_dofs(model.V)[node_map]  # display node -> u dof block
        if np.any(self._node_dof < 0) or not np.allclose(
            model.X[self._node_dof], mesh.geometry.x[node_map, :2], rtol=0, atol=1e-12
        ):
            raise RuntimeError("display nodes do not match the displacement dofs")
        self._node_particle = model.particle_of_dof[self._node_dof]
        self._Q = fem.functionspace(self.mesh, ("DG", 0))
        self._P1 = fem.functionspace(self.mesh, ("Lagrange", 1, (2,)))
        self._p1_dof = _vertex_dofs(self._P1)  # display node -> its P1 dof block
        self._out: dict[str, fem.Function] = {}
        self._writer = None
        self.steps = 0
        self._times: list[float] = []

    # -- geometry and fields ---------------------------------------------------------------
    def _update_geometry(self) -> None:
        m = self.model
        box = m.box
        shift = -np.floor(particle_centroids(m) / box) * box
        x = m.positions()[self._node_dof] + shift[self._node_particle]
        self.mesh.geometry.x[:, :2] = x
        self.mesh.geometry.x[:, 2:] = 0.0

    def _display_function(self, name: str, f: fem.Function) -> fem.Function:
        if f.function_space.mesh is not self.model.mesh:
            raise ValueError(f"field {name!r} does not live on the model's mesh")
        element = f.function_space.ufl_element()
        if f.ufl_shape == () and element.embedded_superdegree == 0:
            return fem.Function(self._Q, name=name)
        if f.ufl_shape == (2,) and not element.discontinuous:
            return fem.Function(self._P1, name=name)
        raise ValueError(f"field {name!r}: only DG0 scalars and continuous Lagrange 2-vectors "
                         "can be written")

    def _copy(self, name: str, f: fem.Function) -> None:
        out = self._out[name]
        if f.ufl_shape == ():
            src = f.function_space.dofmap.list[self._parent_cell, 0]
            out.x.array[self._Q.dofmap.list[:, 0]] = f.x.array[src]
        else:
            # vertex values; the field's space may number its dofs unlike u's
            node_dof = _vertex_dofs(f.function_space)[self._node_map]
            out.x.array.reshape(-1, 2)[self._p1_dof] = f.x.array.reshape(-1, 2)[node_dof]

    # -- writing -----------------------------------------------------------------------------
    def write(self, t: float, fields: dict[str, fem.Function]) -> None:
        """Append the current configuration with ``fields`` at time/step value ``t``."""
        if not self._out:
            self._out = {name: self._display_function(name, f) for name, f in fields.items()}
        elif set(fields) != set(self._out):
            raise ValueError(f"fields {sorted(fields)} differ from the first step's "
                             f"{sorted(self._out)}")
        self._update_geometry()
        for name, f in fields.items():
            self._copy(name, f)
        functions = list(self._out.values())
        if self._writer is None:
            if self.comm.rank == 0:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            self.comm.barrier()
            if self.path.suffix == ".bp":
                self._writer = io.VTXWriter(self.comm, self.path, functions,
                                            mesh_policy=io.VTXMeshPolicy.update)
            else:
                self._writer = io.VTKFile(self.comm, self.path, "w")
        if self.path.suffix == ".bp":
            self._writer.write(float(t))
        else:
            self._writer.write_function(functions, float(t))
            self._times.append(float(t))
            self._write_index()
        self.steps += 1

    def _write_index(self) -> None:
        """The ``.pvd`` collection as VTKFile writes it on close (``<stem>NNNNNN.pvtu``)."""
        if self.comm.rank != 0:
            return
        from hydrogel_dolfinx.storage.rundir import atomic_write_bytes

        stem = self.path.stem
        sets = "".join(f'    <DataSet timestep="{t!r}" part="0" file="{stem}{i:06d}.pvtu" />\n'
                       for i, t in enumerate(self._times))
        text = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="1.0">\n'
                f"  <Collection>\n{sets}  </Collection>\n</VTKFile>\n")
        atomic_write_bytes(self.path, text.encode())

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> FieldWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_back(path, step: int = -1) -> dict:
    """One step (default the last) of a ``.pvd`` file written by :class:`FieldWriter`.

    Returns ``{"time", "points" (n, 2), "cells" (m, 3) indices into points, "cell_data",
    "point_data"}`` with the pieces of all ranks merged, ghost cells dropped and nodes shared
    by pieces merged (so every cell and node appears once).
    """
    import pyvista as pv

    path = Path(path)
    if path.suffix != ".pvd":
        raise ValueError(f"read_back reads .pvd files, got {path.name}")
    reader = pv.get_reader(str(path))
    t = reader.time_values[step]
    reader.set_active_time_value(t)
    grid = reader.read().combine(merge_points=False)
    ghost = grid.cell_data.get("vtkGhostType")
    if ghost is not None and np.any(ghost):
        grid = grid.extract_cells(np.flatnonzero(ghost == 0))
    grid = grid.clean(tolerance=0.0, produce_merge_map=False)
    skip = {"vtkGhostType", "vtkOriginalCellIds", "vtkOriginalPointIds", "vtkOriginalPtIds"}
    # DOLFINx writes VTK_LAGRANGE_TRIANGLE cells (three nodes for an affine mesh)
    (cells,) = grid.cells_dict.values()
    return {
        "time": float(t),
        "points": np.asarray(grid.points[:, :2]),
        "cells": np.asarray(cells),
        "cell_data": {k: np.asarray(grid.cell_data[k]) for k in grid.cell_data.keys()
                      if k not in skip},
        "point_data": {k: np.asarray(grid.point_data[k])[:, :2] if grid.point_data[k].ndim == 2
                       else np.asarray(grid.point_data[k])
                       for k in grid.point_data.keys() if k not in skip},
    }
