"""The node-pair contact law as an energy item of the minimiser.

The law (:mod:`~hydrogel_dolfinx.contact.node_pair`) acts between the gathered surface nodes
of different particles (:mod:`~hydrogel_dolfinx.contact.surface`). Current positions are
``x = X + u``; the cell ``box`` is periodic and the pair distance uses the minimum image
(:mod:`hydrogel_dolfinx.periodic`). The list of candidate pairs is a neighbour list with a
skin (:mod:`hydrogel_dolfinx.neighbors`), rebuilt only when a node has moved more than skin/2
or the box changed; the Hessian's couplings (and the matrix pattern) change only when that
list's pair set does (``pattern_version``).
"""

from __future__ import annotations

import numpy as np
from dolfinx import fem
from petsc4py import PETSc

from hydrogel_dolfinx import neighbors
from hydrogel_dolfinx.analysis.facets import contact_partner
from hydrogel_dolfinx.contact import node_pair as contact
from hydrogel_dolfinx.contact import overlap
from hydrogel_dolfinx.contact.node_pair import ContactLaw
from hydrogel_dolfinx.contact.surface import PairBlocks, Surface
from hydrogel_dolfinx.periodic import minimum_image

__all__ = ["ContactItem"]


class ContactItem:
    """Power-law repulsion between surface nodes of different particles.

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
        self.surface = Surface(V, mesh_data, n_particles)
        self.owner = self.surface.owner
        self.box = np.array(box, dtype=float)
        self.x = self.surface.X.copy()
        self.nlist = neighbors.allocate(self.x, self.owner, self.box, law.rc, self.skin)
        self.rebuilds = 0
        self.pattern_version = 0  # changes with the pair set (the Hessian's couplings)
        self._penetrating = None
        self._blocks = None  # (pattern_version, the PairBlocks of that pair set)

    # -- state -------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return self.surface.n_nodes

    def state_token(self) -> tuple:
        """The item's state beyond u (the cell), for the minimiser's state key."""
        return tuple(self.box)

    def set_box(self, box) -> None:
        self.box = np.array(box, dtype=float)
        self._set_list(neighbors.update(self.nlist, self.x, self.owner, self.box))

    def _set_list(self, nlist: neighbors.NeighborList) -> None:
        if nlist is not self.nlist and not np.array_equal(nlist.pairs, self.nlist.pairs):
            self.pattern_version += 1
        self.nlist = nlist
        self._penetrating = None

    def update(self, u: fem.Function) -> None:
        self.x = self.surface.positions(u)
        if neighbors.needs_rebuild(self.nlist, self.x, self.box):
            self._set_list(
                neighbors.allocate(self.x, self.owner, self.box, self.law.rc, self.skin))
            self.rebuilds += 1
        self._penetrating = None

    def rebuild_candidates(self) -> None:
        """The neighbour list built afresh at the current state, as a run resumed here would
        build it (so that a resumed run repeats the uninterrupted one bit for bit)."""
        self._set_list(neighbors.allocate(self.x, self.owner, self.box, self.law.rc, self.skin))
        self.rebuilds += 1

    def penetrating_nodes(self) -> np.ndarray:
        """Surface nodes (gathered numbering) inside another particle (:mod:`overlap`); each
        rank tests its own nodes and all ranks get all (collective)."""
        if self._penetrating is None:
            s = self.surface
            parallel = s.comm.size > 1
            found = overlap.penetrating_nodes(
                self.x, self.owner, s.rings, self.nlist.pairs, self.box, within=self.law.rc,
                tested=(s.offset, s.offset + s.n_local) if parallel else None)
            # owned ranges are contiguous in rank order: the result stays sorted
            self._penetrating = np.concatenate(s.comm.allgather(found)) if parallel else found
        return self._penetrating

    def admissible(self) -> bool:
        """False if particles interpenetrate: the solver then treats the state as outside the
        domain (infinite energy), like J ≤ 1. Collective; the same answer on every rank."""
        return self.penetrating_nodes().size == 0

    def violation(self) -> str:
        return (f"particles interpenetrate ({self.penetrating_nodes().size} surface nodes "
                "inside another particle)")

    # -- item interface ----------------------------------------------------------------------
    def energy(self) -> float:
        return contact.energy(self.law, self.x, self.nlist.pairs, self.box)

    def add_residual(self, b: PETSc.Vec) -> None:
        self.surface.add_gradient(b, contact.gradient(self.law, self.x, self.nlist.pairs,
                                                      self.box))

    def add_jacobian(self, A: PETSc.Mat) -> None:
        # every listed pair, also those beyond rc (zeros): the matrix keeps its pattern
        if self._blocks is None or self._blocks[0] != self.pattern_version:
            self._blocks = (self.pattern_version, PairBlocks(self.surface, self.nlist.pairs))
        blocks = self._blocks[1]
        pairs = self.nlist.pairs
        if blocks.pairs.size < pairs.shape[0]:  # on several ranks: the pairs with rows here
            pairs = pairs[blocks.pairs]
        blocks.add(A, contact.hessian_blocks(self.law, self.x, pairs, self.box))

    def insert_sparsity(self, pattern) -> None:
        self.surface.insert_pairs(pattern, self.nlist.pairs)

    def remote_couplings(self) -> tuple[np.ndarray, np.ndarray]:
        return self.surface.remote_pairs(self.nlist.pairs)

    def max_step(self, u: fem.Function, du: fem.Function) -> float:
        """No listed pair may close by more than half its distance, and no surface node move
        more than skin/2, so that no pair can jump through the repulsion in one step."""
        step = self.surface.values(du)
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

    # -- what the measurements need ------------------------------------------------------------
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

    def facet_partners(self) -> tuple[np.ndarray, float]:
        """Per surface node the particle of its nearest node of another particle closer than
        the law's rc (-1 if none), and rc as the pairing reach of facing runs."""
        partner = contact_partner(self.x, self.owner, self.nlist.pairs, self.box, self.law.rc)
        return partner, self.law.rc

    def stress(self) -> np.ndarray:
        """Σ_pairs φ'(r) r r̂ ⊗ r̂ (the virial of the pair forces, an energy): divided by an
        area, the stress the contact layer carries beside the network."""
        pairs = self.active_pairs()
        if pairs.size == 0:
            return np.zeros((2, 2))
        d = minimum_image(self.x[pairs[:, 0]] - self.x[pairs[:, 1]], self.box)
        r = np.linalg.norm(d, axis=1)
        dphi = contact.pair_potential(self.law, r)[1]
        return np.einsum("p,pi,pj->ij", dphi / r, d, d)

    def summary(self) -> dict:
        """Columns of a compression row that describe this contact model's state."""
        return {"n_node_pairs": int(len(self.active_pairs())),
                "min_pair_distance_over_R": self.min_distance() / self.law.R}
