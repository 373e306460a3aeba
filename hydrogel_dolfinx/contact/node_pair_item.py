"""The node-pair contact law as an energy item of :class:`~hydrogel_dolfinx.solver.Equilibrium`.

Surface nodes are the displacement dofs on the boundary curve of each particle. Each rank owns
some of them; every rank keeps the positions of *all* surface nodes (gathered at each update —
surface nodes are few compared with the mesh), so a pair whose nodes live on different ranks
is seen by both. Energy is computed redundantly (same value everywhere); each rank adds the
gradient to its owned rows and the Hessian rows of its owned nodes, with global indices.

Current positions are ``x = X + u``; the cell ``box`` is periodic and the pair distance uses
the minimum image (:mod:`hydrogel_dolfinx.periodic`). The list of candidate pairs is a
neighbour list with a skin (:mod:`hydrogel_dolfinx.neighbors`), rebuilt only when a node has
moved more than skin/2 or the box changed.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from dolfinx import fem
from petsc4py import PETSc

from hydrogel_dolfinx import neighbors
from hydrogel_dolfinx.contact import node_pair as contact
from hydrogel_dolfinx.contact import overlap
from hydrogel_dolfinx.contact.node_pair import ContactLaw
from hydrogel_dolfinx.geometry import particle_surface

__all__ = ["ContactItem", "surface_nodes"]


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


class ContactItem:
    """Power-law repulsion between surface nodes of different particles (see :mod:`contact`).

    Args:
        V: vector P1/P2 space of the displacement.
        mesh_data: the packing mesh (its ``surface_{k}`` groups are the particles' surfaces).
        n_particles: number of particles.
        law: the pair law (V0, R, a, rc).
        box: periodic cell side lengths (Lx, Ly); change it with :meth:`set_box`.
        skin: neighbour-list skin (default R/2).
    """

    def __init__(self, V, mesh_data, n_particles: int, law: ContactLaw, box, skin=None):
        self.law = law
        self.skin = 0.5 * law.R if skin is None else float(skin)
        self.comm = V.mesh.comm
        imap = V.dofmap.index_map
        self._imap = imap
        self._blocks, owner_local = surface_nodes(V, mesh_data, n_particles)
        X_local = V.tabulate_dof_coordinates()[self._blocks, :2]
        gblocks = imap.local_to_global(self._blocks).astype(np.int64)
        parts = self.comm.allgather((gblocks, owner_local, X_local))
        self.global_blocks = np.concatenate([p[0] for p in parts])
        self.owner = np.concatenate([p[1] for p in parts])
        self.X = np.concatenate([p[2] for p in parts])
        counts = [p[0].size for p in parts]
        self._offset = int(np.sum(counts[: self.comm.rank]))
        self._n_local = counts[self.comm.rank]
        self.box = np.array(box, dtype=float)
        self.x = self.X.copy()
        self.nlist = neighbors.allocate(self.x, self.owner, self.box, law.rc, self.skin)
        self.rebuilds = 0
        self.pattern_version = 0  # changes with the pair set (the Hessian's couplings)
        self.rings = overlap.surface_rings(self.X, self.owner)
        self._penetrating = None

    # -- state -------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return self.X.shape[0]

    def set_box(self, box) -> None:
        self.box = np.array(box, dtype=float)
        self._set_list(neighbors.update(self.nlist, self.x, self.owner, self.box))

    def _set_list(self, nlist: neighbors.NeighborList) -> None:
        if nlist is not self.nlist and not np.array_equal(nlist.pairs, self.nlist.pairs):
            self.pattern_version += 1
        self.nlist = nlist
        self._penetrating = None

    def _gather(self, values_local: np.ndarray) -> np.ndarray:
        return np.concatenate(self.comm.allgather(values_local))

    def update(self, u: fem.Function) -> None:
        u_local = u.x.array.reshape(-1, 2)[self._blocks]
        self.x = self.X + self._gather(u_local)
        if neighbors.needs_rebuild(self.nlist, self.x, self.box):
            self._set_list(
                neighbors.allocate(self.x, self.owner, self.box, self.law.rc, self.skin))
            self.rebuilds += 1
        self._penetrating = None

    def penetrating_nodes(self) -> np.ndarray:
        """Surface nodes (gathered numbering) inside another particle (:mod:`overlap`)."""
        if self._penetrating is None:
            self._penetrating = overlap.penetrating_nodes(
                self.x, self.owner, self.rings, self.nlist.pairs, self.box, within=self.law.rc
            )
        return self._penetrating

    def admissible(self) -> bool:
        """False if particles interpenetrate: the solver then treats the state as outside the
        domain (infinite energy), like J ≤ 1. Same answer on every rank (all nodes gathered)."""
        return self.penetrating_nodes().size == 0

    def violation(self) -> str:
        return (f"particles interpenetrate ({self.penetrating_nodes().size} surface nodes "
                "inside another particle)")

    # -- item interface ----------------------------------------------------------------------
    def energy(self) -> float:
        return contact.energy(self.law, self.x, self.nlist.pairs, self.box)

    def add_residual(self, b: PETSc.Vec) -> None:
        g = contact.gradient(self.law, self.x, self.nlist.pairs, self.box)
        mine = g[self._offset : self._offset + self._n_local]
        gb = self.global_blocks[self._offset : self._offset + self._n_local]
        idx = np.column_stack([2 * gb, 2 * gb + 1]).ravel().astype(PETSc.IntType)
        b.setValues(idx, mine.ravel(), addv=PETSc.InsertMode.ADD_VALUES)
        b.assemblyBegin()
        b.assemblyEnd()

    def _owned_rows(self):
        r0, r1 = self._imap.local_range
        return 2 * r0, 2 * r1

    def add_jacobian(self, A: PETSc.Mat) -> None:
        rows, cols, vals = contact.hessian_coo(
            self.law, self.x, self.nlist.pairs, self.box, index=self.global_blocks
        )
        lo, hi = self._owned_rows()
        keep = (rows >= lo) & (rows < hi)
        if not np.any(keep):
            return
        H = sp.csr_matrix(
            (vals[keep], (rows[keep] - lo, cols[keep])), shape=(hi - lo, 2 * self._imap.size_global)
        )
        H.sum_duplicates()
        nonempty = np.nonzero(np.diff(H.indptr))[0]
        H = H[nonempty]
        A.setValuesIJV(
            H.indptr.astype(PETSc.IntType),
            H.indices.astype(PETSc.IntType),
            H.data,
            addv=PETSc.InsertMode.ADD_VALUES,
            rowmap=(nonempty + lo).astype(PETSc.IntType),
        )

    def insert_sparsity(self, pattern) -> None:
        pairs = self.nlist.pairs
        if pairs.size == 0:
            return
        local = self._imap.global_to_local(self.global_blocks.astype(np.int64))
        i_loc, j_loc = local[pairs[:, 0]], local[pairs[:, 1]]
        both = (i_loc >= 0) & (j_loc >= 0)  # otherwise PETSc allocates the entry itself
        i_loc, j_loc = i_loc[both], j_loc[both]
        n_owned = self._imap.size_local
        r = np.concatenate([i_loc, j_loc])
        c = np.concatenate([j_loc, i_loc])
        own = r < n_owned
        adj = sp.csr_matrix(
            (np.ones(own.sum()), (r[own], c[own])),
            shape=(n_owned, self._imap.size_local + self._imap.num_ghosts),
        )
        for row in np.nonzero(np.diff(adj.indptr))[0]:
            cols = adj.indices[adj.indptr[row] : adj.indptr[row + 1]].astype(np.int32)
            pattern.insert(np.array([row], dtype=np.int32), cols)

    def max_step(self, u: fem.Function, du: fem.Function) -> float:
        """No listed pair may close by more than half its distance, and no surface node move
        more than skin/2, so that no pair can jump through the repulsion in one step."""
        step = self._gather(du.x.array.reshape(-1, 2)[self._blocks])
        alpha = 1.0
        move = np.max(np.linalg.norm(step, axis=1)) if step.size else 0.0
        if move > 0:
            alpha = min(alpha, 0.5 * self.skin / move)
        pairs = self.nlist.pairs
        if pairs.size:
            r = contact.pair_distances(self.x, pairs, self.box)
            rel = np.linalg.norm(step[pairs[:, 0]] - step[pairs[:, 1]], axis=1)
            with np.errstate(divide="ignore"):
                alpha = min(alpha, float(np.min(0.5 * r / rel, initial=np.inf)))
        return alpha

    # -- diagnostics -------------------------------------------------------------------------
    def active_pairs(self) -> np.ndarray:
        """Pairs currently within the cut-off."""
        pairs = self.nlist.pairs
        if pairs.size == 0:
            return pairs
        return pairs[contact.pair_distances(self.x, pairs, self.box) < self.law.rc]

    def contacts(self) -> set[tuple[int, int]]:
        """Particle pairs (k < l) with at least one active node pair."""
        p = self.owner[self.active_pairs()]
        return {(int(min(a, b)), int(max(a, b))) for a, b in p}

    def min_distance(self) -> float:
        pairs = self.nlist.pairs
        if pairs.size == 0:
            return np.inf
        return float(contact.pair_distances(self.x, pairs, self.box).min())

