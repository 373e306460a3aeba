"""The particles' surfaces as every contact model sees them, and their place in the FE system.

Surface nodes are the displacement dofs on the boundary curve of each particle (the physical
group ``surface_{k}``). Each rank owns some of them; every rank keeps the positions of *all*
surface nodes, gathered at each update (surface nodes are few compared with the mesh), so a
contact between nodes that live on different ranks is seen by both. A contact model computes
its energy redundantly (the same value everywhere) on the gathered nodes, numbered
``0 .. n_nodes − 1`` in rank order; :class:`Surface` adds the gradient to the owned entries and
the Hessian to the owned rows of the FE system, with global indices, and inserts the
couplings into its sparsity pattern.

Each particle's boundary is a closed polygon through its surface nodes (:func:`surface_rings`),
ordered by polar angle about the particle's centre in the dry (circular) configuration; the
order is kept as the particle deforms.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from dolfinx import fem
from numpy.typing import ArrayLike, NDArray
from petsc4py import PETSc

from hydrogel_dolfinx.contact.sparse_sum import CsrSum
from hydrogel_dolfinx.geometry import particle_surface

__all__ = ["HessianScatter", "PairBlocks", "Surface", "surface_nodes", "surface_rings"]


def surface_nodes(V: fem.FunctionSpace, mesh_data, n_particles: int):
    """Owned surface dof blocks of V and their particle index."""
    n_owned = V.dofmap.index_map.size_local
    blocks, owner = [], []
    for k in range(n_particles):
        b = fem.locate_dofs_topological(V, 1, particle_surface(mesh_data, k))
        b = b[b < n_owned]
        blocks.append(b)
        owner.append(np.full(b.size, k, dtype=np.int64))
    blocks = np.concatenate(blocks).astype(np.int32)
    owner = np.concatenate(owner)
    order = np.argsort(blocks, kind="stable")
    return blocks[order], owner[order]


def surface_rings(X: ArrayLike, owner: ArrayLike) -> list[NDArray[np.int64]]:
    """For each particle (owner value 0..K−1), its node indices in boundary order (ccw)."""
    X = np.asarray(X, dtype=float)
    owner = np.asarray(owner)
    rings = []
    for k in range(int(owner.max()) + 1 if owner.size else 0):
        idx = np.flatnonzero(owner == k)
        if idx.size < 3:
            raise ValueError(f"particle {k} has {idx.size} surface nodes; a ring needs >= 3")
        c = X[idx].mean(axis=0)
        angle = np.arctan2(X[idx, 1] - c[1], X[idx, 0] - c[0])
        rings.append(idx[np.argsort(angle, kind="stable")])
    return rings


class Surface:
    """The gathered surface nodes of a packing and their dofs in the FE system.

    ``X`` (n, 2) dry positions, ``owner`` (n,) particle, ``rings`` boundary order,
    ``global_blocks`` (n,) global dof block of each node; ``blocks`` the owned local blocks of
    this rank, which are nodes ``offset .. offset + n_local − 1`` of the gathered numbering.
    """

    def __init__(self, V: fem.FunctionSpace, mesh_data, n_particles: int):
        self.comm = V.mesh.comm
        self.imap = V.dofmap.index_map
        self.blocks, owner_local = surface_nodes(V, mesh_data, n_particles)
        X_local = V.tabulate_dof_coordinates()[self.blocks, :2]
        gblocks = self.imap.local_to_global(self.blocks).astype(np.int64)
        parts = self.comm.allgather((gblocks, owner_local, X_local))
        self.global_blocks = np.concatenate([p[0] for p in parts])
        self.owner = np.concatenate([p[1] for p in parts])
        self.X = np.concatenate([p[2] for p in parts])
        counts = [p[0].size for p in parts]
        self.offset = int(np.sum(counts[: self.comm.rank]))
        self.n_local = counts[self.comm.rank]
        self.rings = surface_rings(self.X, self.owner)
        # local dof block of every gathered node on this rank (owned or ghost), −1 if none
        self.local_blocks = self.imap.global_to_local(self.global_blocks.astype(np.int64))

    @property
    def n_nodes(self) -> int:
        return self.X.shape[0]

    def gather(self, values_local: np.ndarray) -> np.ndarray:
        """Per-node values of the owned nodes of every rank, in the gathered numbering."""
        return np.concatenate(self.comm.allgather(values_local))

    def values(self, f: fem.Function) -> np.ndarray:
        """(n, 2) values of a vector function at all surface nodes."""
        return self.gather(f.x.array.reshape(-1, 2)[self.blocks])

    def positions(self, u: fem.Function) -> np.ndarray:
        """Current positions x = X + u of all surface nodes."""
        return self.X + self.values(u)

    def add_gradient(self, b: PETSc.Vec, g: np.ndarray) -> None:
        """Add the owned rows of the gathered gradient ``g`` (n, 2) to ``b`` (global)."""
        mine = g[self.offset: self.offset + self.n_local]
        gb = self.global_blocks[self.offset: self.offset + self.n_local]
        idx = np.column_stack([2 * gb, 2 * gb + 1]).ravel().astype(PETSc.IntType)
        b.setValues(idx, mine.ravel(), addv=PETSc.InsertMode.ADD_VALUES)
        b.assemblyBegin()
        b.assemblyEnd()

    def hessian_scatter(self, rows, cols) -> HessianScatter:
        """How COO triplets at global dofs ``(rows, cols)`` add to the owned rows (reuse it
        while the triplets' positions stay the same)."""
        return HessianScatter(self, rows, cols)

    def global_dofs(self, nodes: np.ndarray) -> np.ndarray:
        """Interleaved global dof index 2 b + c of gathered nodes, per node: the ``index``
        of the COO helpers."""
        return self.global_blocks[nodes]

    def insert_pairs(self, pattern, pairs: np.ndarray) -> None:
        """Insert the couplings of node pairs (gathered numbering) into a sparsity pattern;
        pairs whose nodes are not both local to this rank are :meth:`remote_pairs`."""
        if pairs.size == 0:
            return
        local = self.local_blocks
        i_loc, j_loc = local[pairs[:, 0]], local[pairs[:, 1]]
        both = (i_loc >= 0) & (j_loc >= 0)
        i_loc, j_loc = i_loc[both], j_loc[both]
        n_owned = self.imap.size_local
        r = np.concatenate([i_loc, j_loc])
        c = np.concatenate([j_loc, i_loc])
        own = r < n_owned
        adj = sp.csr_matrix((np.ones(own.sum()), (r[own], c[own])),
                            shape=(n_owned, self.imap.size_local + self.imap.num_ghosts))
        for row in np.nonzero(np.diff(adj.indptr))[0]:
            cols = adj.indices[adj.indptr[row]: adj.indptr[row + 1]].astype(np.int32)
            pattern.insert(np.array([row], dtype=np.int32), cols)

    def remote_pairs(self, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The couplings of node pairs that :meth:`insert_pairs` cannot insert: owned row,
        column not local to this rank; as (rows, cols) of global dof blocks."""
        local = self.local_blocks
        r = np.concatenate([pairs[:, 0], pairs[:, 1]]) if pairs.size else np.zeros(0, int)
        c = np.concatenate([pairs[:, 1], pairs[:, 0]]) if pairs.size else np.zeros(0, int)
        keep = (local[r] >= 0) & (local[r] < self.imap.size_local) & (local[c] < 0)
        return self.global_blocks[r[keep]], self.global_blocks[c[keep]]

    def local_index(self) -> np.ndarray:
        """Gathered surface-node index of every local dof block (owned and ghost), −1 if none."""
        glob = self.imap.local_to_global(
            np.arange(self.imap.size_local + self.imap.num_ghosts, dtype=np.int32))
        order = np.argsort(self.global_blocks)
        sorted_blocks = self.global_blocks[order]
        pos = np.minimum(np.searchsorted(sorted_blocks, glob), sorted_blocks.size - 1)
        return np.where(sorted_blocks[pos] == glob, order[pos], -1)


class HessianScatter:
    """COO triplets at fixed global dofs, summed (in scipy's order, :mod:`~.sparse_sum`) into
    the owned rows and laid out for one ``setValuesIJV`` call."""

    def __init__(self, surface: Surface, rows, cols):
        rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
        r0, r1 = surface.imap.local_range
        lo, hi = 2 * r0, 2 * r1
        self._keep = np.flatnonzero((rows >= lo) & (rows < hi))
        self._sum = CsrSum(rows[self._keep] - lo, cols[self._keep],
                           (hi - lo, 2 * surface.imap.size_global))
        indptr = self._sum.indptr
        nonempty = np.flatnonzero(np.diff(indptr))
        self._indptr = np.r_[indptr[nonempty], indptr[-1]].astype(PETSc.IntType)
        self._indices = self._sum.indices.astype(PETSc.IntType)
        self._rowmap = (nonempty + lo).astype(PETSc.IntType)

    def add(self, A: PETSc.Mat, vals) -> None:
        """A += the triplets' values ``vals`` (ADD_VALUES, owned rows)."""
        if self._keep.size == 0:
            return
        data = self._sum.values(np.asarray(vals).reshape(-1)[self._keep])
        A.setValuesIJV(self._indptr, self._indices, data, addv=PETSc.InsertMode.ADD_VALUES,
                       rowmap=self._rowmap)


class PairBlocks:
    """The owned 2×2 blocks of a pair Hessian, laid out once per pair list.

    A pair ``(i, j)`` with stiffness ``K`` contributes ``+K`` to blocks ``(i, i)``, ``(j, j)``
    and ``−K`` to ``(i, j)``, ``(j, i)``. Which blocks those are, and where duplicates meet,
    depends only on the pairs, so it is computed once per list; :meth:`add` then sums the
    blocks with ``bincount`` and adds them to the matrix in one blocked call.
    """

    def __init__(self, surface: Surface, pairs: np.ndarray):
        gb = surface.global_blocks
        m = pairs.shape[0]
        i, j = pairs[:, 0], pairs[:, 1]
        rows, cols = gb[np.r_[i, j, i, j]], gb[np.r_[i, j, j, i]]
        r0, r1 = surface.imap.local_range
        own = (rows >= r0) & (rows < r1)
        self._entry = np.flatnonzero(own)  # which of the 4m block entries are ours
        pair = self._entry % max(m, 1)
        # the pairs with a row here: in parallel the others need no stiffness on this rank
        self.pairs = np.unique(pair)
        self._pair = np.searchsorted(self.pairs, pair)
        self._sign = np.where(self._entry < 2 * m, 1.0, -1.0)
        n = surface.imap.size_global
        key = rows[own] * n + cols[own]
        unique, self._slot = np.unique(key, return_inverse=True)
        block_rows, self.indices = unique // n, (unique % n).astype(PETSc.IntType)
        self.rowmap, starts = np.unique(block_rows, return_index=True)
        self.indptr = np.r_[starts, unique.size].astype(PETSc.IntType)
        self.rowmap = self.rowmap.astype(PETSc.IntType)
        self.n_blocks = unique.size

    def add(self, A: PETSc.Mat, K: np.ndarray) -> None:
        """A += the pair blocks of stiffnesses ``K`` (len(self.pairs), 2, 2) of the pairs
        :attr:`pairs` (indices into the pair list) (ADD_VALUES, owned rows)."""
        if self.n_blocks == 0:
            return
        vals = (self._sign[:, None] * K[self._pair].reshape(-1, 4))
        data = np.column_stack([np.bincount(self._slot, vals[:, c], self.n_blocks)
                                for c in range(4)])
        A.setValuesBlockedIJV(self.indptr, self.indices, data.ravel(),
                              addv=PETSc.InsertMode.ADD_VALUES, rowmap=self.rowmap)
