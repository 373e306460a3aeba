"""The sharp point–edge barrier (:mod:`~hydrogel_dolfinx.contact.barrier`) as an energy item
of the minimiser.

The kernel runs on the gathered surface nodes of every rank (:mod:`~.surface`), so the energy
is the same everywhere and each rank adds its owned rows. The item turns the kernel's
guarantees into the minimiser's: ``max_step`` is the collision-free fraction of a step
(continuous collision detection, times ``margin`` < 1 so a step never ends at contact), and
``admissible`` is False for intersecting surfaces, which therefore have infinite energy — no
accepted state and no line-search point ever intersects. The barrier acts on P1 surfaces
(straight edges between the nodes).

The stiffness (:func:`stiffness`) is fixed by the contact pressure ``p_half`` at which two
flat free-swollen surfaces rest ``dhat/2`` apart. Both surfaces' vertices press on the other's
edges, so the pressure across a gap ``d`` between surfaces of tangential stretch λ is
``p = 2 κ |b'(d)| / λ``; with λ = √J0 (free swelling) and ``|b'(dhat/2)| = dhat (ln 2 + 1/2)``,

    κ = p_half √J0 / (2 dhat (ln 2 + 1/2)).

So the contact force at a given gap scales with the load the packing carries (NkT): at
Π = p_half the gaps are about dhat/2, at 3 p_half about 0.29 dhat (the log barrier never
lets them close), and the relative gap d/dhat at a given pressure does not depend on dhat —
the same conditioning of Newton's method for every dhat.
"""

from __future__ import annotations

import math

import numpy as np
from dolfinx import fem
from petsc4py import PETSc

from hydrogel_dolfinx import neighbors
from hydrogel_dolfinx.analysis.facets import contact_partner
from hydrogel_dolfinx.contact.barrier import BarrierLaw, PeriodicBarrier
from hydrogel_dolfinx.contact.smooth_barrier import SmoothPeriodicBarrier
from hydrogel_dolfinx.contact.surface import Surface

__all__ = ["BarrierItem", "stiffness"]


def stiffness(dhat: float, pressure: float, j0: float) -> float:
    """κ of the module docstring: two flat free-swollen surfaces sit dhat/2 apart under the
    contact pressure ``pressure`` (NkT)."""
    return pressure * math.sqrt(j0) / (2.0 * dhat * (math.log(2.0) + 0.5))


class BarrierItem:
    """Point–edge barrier with self-contact between the surfaces of all particles.

    Args:
        V: vector P1 space of the displacement.
        mesh_data: the packing mesh (its ``surface_{k}`` groups are the particles' surfaces).
        n_particles: number of particles.
        law: the barrier (dhat, κ).
        box: periodic cell side lengths; change it with :meth:`set_box`.
        skin: candidate-list skin (default: the larger of dhat and the dry surface spacing,
            so that the list is rebuilt about once per half spacing of motion).
        margin: share of the collision-free step a step may use.
        smooth: the partition-of-unity energy (:mod:`~.smooth_barrier`) instead of the plain
            pair sum.
    """

    def __init__(self, V, mesh_data, n_particles: int, law: BarrierLaw, box, skin=None,
                 margin: float = 0.9, smooth: bool = False):
        if V.ufl_element().embedded_superdegree != 1:
            raise ValueError("the barrier contact acts on P1 surfaces: use degree 1")
        self.law = law
        self.margin = margin
        self.surface = Surface(V, mesh_data, n_particles)
        self.owner = self.surface.owner
        X = self.surface.X
        spacing = min(float(np.min(np.linalg.norm(X[r] - X[np.roll(r, -1)], axis=1)))
                      for r in self.surface.rings)
        self.skin = max(law.dhat, spacing) if skin is None else float(skin)
        kernel = SmoothPeriodicBarrier if smooth else PeriodicBarrier
        self.kernel = kernel(X, self.surface.rings, self.owner, law, skin=self.skin)
        self.box = np.array(box, dtype=float)
        self.x = X.copy()
        self.kernel.update(self.x, self.box)
        self._pairs = self.kernel.coupling_pairs()
        self.pattern_version = 0
        self._scatter = None  # (the kernel's Hessian pattern, its HessianScatter)
        self._violation: str | None = None
        self._checked = False  # _violation is that of the current state

    # -- state -------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return self.surface.n_nodes

    def state_token(self) -> tuple:
        """The item's state beyond u (the cell), for the minimiser's state key."""
        return tuple(self.box)

    def set_box(self, box) -> None:
        self.box = np.array(box, dtype=float)
        self._refresh()

    def update(self, u: fem.Function) -> None:
        self.x = self.surface.positions(u)
        self._refresh()

    def rebuild_candidates(self) -> None:
        """Candidates built afresh at the current state, as a run resumed here would build
        them (so that a resumed run repeats the uninterrupted one bit for bit)."""
        self._refresh(rebuild=True)

    def _refresh(self, rebuild: bool = False) -> None:
        self._checked = False
        before = self.kernel.rebuilds
        self.kernel.update(self.x, self.box, rebuild=rebuild)
        if self.kernel.rebuilds != before:
            pairs = self.kernel.coupling_pairs()
            if not np.array_equal(pairs, self._pairs):
                self._pairs = pairs
                self.pattern_version += 1

    def admissible(self) -> bool:
        """False if any two surface edges cross, or the kernel's law has another reason
        (same answer on every rank)."""
        if not self._checked:  # once per state: the line search asks again at its points
            self._violation = self.kernel.inadmissible()
            self._checked = True
        return self._violation is None

    def violation(self) -> str:
        return self._violation or "particle surfaces intersect"

    # -- item interface ----------------------------------------------------------------------
    def energy(self) -> float:
        return self.kernel.energy()

    def add_residual(self, b: PETSc.Vec) -> None:
        self.surface.add_gradient(b, self.kernel.gradient())

    def add_jacobian(self, A: PETSc.Mat) -> None:
        H = self.kernel.hessian()
        key = self.kernel.hessian_pattern()
        if key is None or self._scatter is None or self._scatter[0] != key:
            coo = H.tocoo()  # the CSR's entries in their order
            g = self.surface.global_blocks
            rows = 2 * g[coo.row // 2] + coo.row % 2
            cols = 2 * g[coo.col // 2] + coo.col % 2
            self._scatter = (key, self.surface.hessian_scatter(rows, cols))
        self._scatter[1].add(A, H.data)

    def insert_sparsity(self, pattern) -> None:
        self.surface.insert_pairs(pattern, self._pairs)

    def remote_couplings(self) -> tuple[np.ndarray, np.ndarray]:
        return self.surface.remote_pairs(self._pairs)

    def max_step(self, u: fem.Function, du: fem.Function) -> float:
        alpha = self.kernel.max_step(self.surface.values(du))
        return 1.0 if alpha >= 1.0 else self.margin * alpha

    # -- what the measurements need ------------------------------------------------------------
    def active_pairs(self) -> np.ndarray:
        """(vertex, edge) pairs closer than dhat."""
        return self.kernel.active_pairs()

    def contacts(self) -> set[tuple[int, int]]:
        """Particle pairs (k < l) with at least one vertex–edge pair closer than dhat."""
        return {(a, b) for a, b in self.kernel.contacts() if a != b}

    def min_distance(self) -> float:
        return self.kernel.min_distance()

    def reach_partners(self) -> tuple[np.ndarray, float]:
        """The node-pair partner rule with the cut-off dhat + the longest current surface edge
        (a node facing a surface within dhat has a node of it that close): per surface node
        the particle of its nearest node of another particle within the cut-off (-1 if
        none), and the cut-off. Particles up to one edge beyond dhat apart pass it."""
        x, rings = self.x, self.surface.rings
        longest = max(float(np.max(np.linalg.norm(x[r] - x[np.roll(r, -1)], axis=1)))
                      for r in rings)
        cutoff = self.kernel.reach + longest
        pairs = neighbors.allocate(x, self.owner, self.box, cutoff, 0.0).pairs
        return contact_partner(x, self.owner, pairs, self.box, cutoff), cutoff

    def facet_partners(self) -> tuple[np.ndarray, float]:
        """:meth:`reach_partners` kept only where the two particles touch (a vertex–edge gap
        below dhat somewhere): a facet joins particles in contact, and its nodes and ends are
        those of the reach rule (the junction vertices are matched within 1.5 × the cut-off;
        ends of runs cut at dhat itself lie too far from their junction for that)."""
        partner, cutoff = self.reach_partners()
        touching = np.zeros((len(self.surface.rings),) * 2, dtype=bool)
        for k, m in self.contacts():
            touching[k, m] = touching[m, k] = True
        has = partner >= 0
        keep = np.zeros_like(has)
        keep[has] = touching[self.owner[has], partner[has]]
        return np.where(keep, partner, -1), cutoff

    def stress(self) -> np.ndarray:
        """Σ y ⊗ ∂E/∂y over the contact vertices (the virial of the barrier forces)."""
        return self.kernel.virial()

    def summary(self) -> dict:
        return {"n_barrier_pairs": int(len(self.active_pairs())),
                "self_contacts": self.kernel.self_contacts(),
                "min_gap_over_dhat": self.min_distance() / self.law.dhat}
