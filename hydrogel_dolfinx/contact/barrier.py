r"""Sharp point–edge barrier contact in a periodic rectangular cell (pure numpy + ``ipctk``).

Model
-----
The surface of particle ``k`` is the closed polygon (ring) through its surface vertices. Every
surface vertex ``v`` interacts with every surface edge ``e`` (of other particles, of periodic
images, and of its own particle except the edges near ``v`` along the ring, see
*Self-contact*) through the IPC log barrier on the point–edge distance ``d = d(v, e)``:

    E = sum_{(v, e): d < dhat}  w_v * kappa * b(d),
    b(d)   = -(d - dhat)^2 ln(d / dhat)                          (0 < d < dhat; 0 beyond),
    b'(d)  = -2 (d - dhat) ln(d / dhat) - (d - dhat)^2 / d,
    b''(d) = -2 ln(d / dhat) - 4 (d - dhat) / d + (d - dhat)^2 / d^2,

``w_v = (|X_v - X_prev| + |X_next - X_v|) / 2`` the surface length vertex ``v`` represents, from
the REST (dry) positions ``X``, ``dhat`` and ``kappa`` from :class:`BarrierLaw`. ``b`` is C^2 at
``dhat`` and ``+inf`` at contact, and the point–edge distance is C^1 across its closest-feature
changes, so ``E`` is C^1 (C^2 away from them).

*The plain pair sum and its discretisation error.* Two edges that share a node ``u`` both
measure ``|v - u|`` when ``v``'s closest point on them is ``u``, so the sum counts such a contact
twice: a vertex at a fixed gap ``d`` above a flat surface of node spacing ``h`` has between 1 and
2.6 × ``w kappa b(d)`` as it slides past a node (probe: ``dhat = 0.1``, ``h = 0.2``,
``d = 0.05``), within a lateral window of ``sqrt(dhat^2 - d^2)`` of each node. That is a ripple
of the energy along the surface — tangential forces, a friction of the discretisation. Its
window shrinks with dhat but its force does not: sliding a flat surface over another with the
nodes in registry meets up to 0.14–0.31 of the normal force for every dhat = 0.1 … 0.01 and
h = 0.1 … 0.035 (``benchmarks/contact_friction.py``), so it does not vanish as dhat → 0 and
barrier facets slip less than frictionless ones would. Three ways to remove it were tried
and rejected: ipctk's ``OGC`` collision set (mutually feasible closest features) makes
``E`` discontinuous — it jumps by ~15 % between neighbouring positions of two touching
circles, and Newton's line search stalled on it; its
``IMPROVED_MAX_APPROX`` set drops to 0 × above a node of a flat surface; and subtracting each
node shared by two counted edges once (exact for flat and convex surfaces) leaves
``-b(|v - u|)`` uncompensated at concave nodes, a strongly concave energy on which the
inertia-controlled Newton needed shifts of 1e3–1e4 and stopped at its iteration limit.
What does remove it, :mod:`~hydrogel_dolfinx.contact.smooth_barrier` (``--contact
smooth-barrier``), weights each edge by a partition of unity along the surface instead.

How ``ipctk`` (1.6.1) computes exactly this (probed; the tests check each fact)
------------------------------------------------------------------------------
* ``BarrierPotential(dhat, kappa)`` evaluates its barrier on SQUARED distances: one vertex at
  ``d = 0.05`` from an edge, ``dhat = 0.1``, ``kappa = 1`` has energy
  ``ipctk.barrier(d^2, dhat^2) = -(d^2 - dhat^2)^2 ln(d^2/dhat^2) = 2 (d + dhat)^2 b(d)``
  (7.80e-5, against ``b(0.05) = 1.73e-3``). ``use_physical_barrier=True`` only rescales that by
  ``1 / (dhat * barrier.units(dhat)) = 1/dhat^3``; no built-in barrier is ``b`` on ``d``.
* ``ipctk.Barrier`` can be subclassed in Python. :class:`DistanceBarrier` implements
  ``bt(s, shat) = b(sqrt(s), sqrt(shat))`` with ``bt' = b'(d) / (2 d)`` and
  ``bt'' = (b''(d) - b'(d)/d) / (4 d^2)``, so ``BarrierPotential(DistanceBarrier(), dhat, .)``
  is exactly ``b`` on the distance. Two pitfalls: the Python object must outlive the potential
  (a temporary gives "Tried to call pure virtual function"), and ipctk's TBB workers cannot take
  the GIL held by the calling thread, so with more than one ipctk thread the evaluation
  deadlocks. Lowering the count around each evaluation is not enough: workers that a parallel
  build or CCD left in TBB's arena can still take a task of the next, serial, evaluation (a
  16-particle run hung so at its 62nd state: a TBB worker inside ``BarrierPotential::gradient``
  waiting for the GIL, the main thread waiting for the worker). So this module sets one ipctk
  thread for the whole process on import, before any parallel call, and :func:`serial_ipctk`
  only re-asserts it. The Python callback costs about 1.7 us per collision per Hessian (2048
  vertices, 1247 collisions: Hessian 3.2 ms, the C++ barrier 1.1 ms).
* ``NormalCollisions.use_area_weighting = True`` (``IPC`` set) gives an edge–vertex collision
  the weight ``vertex_area(v) / 2`` (the half is the convergent formulation's: both sides of a
  contact count); vertex–vertex collisions (closest point at an edge end) are merged per vertex
  pair with the weights of all pairs that produced them added. Hence with ``vertex_areas = w``
  (ipctk's barycentric area: exactly ``w_v`` for a ring) and stiffness ``2 kappa``::

      E_ipctk = sum_c (2 kappa) weight_c bt(d_c^2, dhat^2) = kappa sum_(v,e) w_v b(d).

Periodic images
---------------
ipctk has no periodic cell, so the collision mesh holds the ORIGINAL vertices and edges plus
ghost copies. Input positions ``x`` are unwrapped; at every candidate rebuild each particle is
shifted as a whole by the lattice vector ``t_k box`` putting its vertex centroid in ``[0, L)``
(``t_k`` integer, kept until the next rebuild), giving the originals ``y = x + t_owner box``.
With ``ext_i = max(0, -min y_i, max y_i - L_i)`` (how far originals stick out of the cell along
axis ``i``) and the search distance ``delta``, the ghost edges are the images ``f + s box``,
``s`` in ``{-1, 0, 1}^2 \ {0}``, of the edges ``f`` whose bounding box, shifted, meets the cell
inflated by ``reach = ext + delta``; their ends are the ghost vertices. Collision vertex ``c``
copies original ``map[c]`` with shift ``img[c]``: ``Y_c = y[map] + img box``; gradients and
Hessians return through ``D = kron(P, I_2)``, ``P_{c, map[c]} = 1``: ``g = D^T g_c``,
``H = D^T H_c D``. Only edge–vertex candidates whose VERTEX is an original are kept (ghost
vertices matter only as ends of ghost edges), so each physical pair is counted once. (The map
is applied here, not as ``CollisionMesh``'s ``displacement_map``, which segfaulted in a check.)

*Completeness.* Let ``v`` be an original and ``p`` a point of an image ``f + t box`` of edge
``f`` with ``|p - y_v| < delta``. Then ``p`` lies in the cell inflated by ``ext + delta``, so the
shifted bounding box of ``f`` meets it. Also ``p - t box`` is a point of the original ``f``,
inside the cell inflated by ``ext``, so ``|t_i| L_i <= L_i + 2 ext_i + delta``: the check
``2 ext_i + delta < L_i`` (else ``ValueError``, the cell is too small) forces ``|t_i| <= 1``.
Hence the pair is represented with ``v`` original, exactly once.

Candidates and the skin rule
----------------------------
At a rebuild (reference positions ``x_ref``) ipctk's broad phase runs with inflation
``(dhat + skin) / 2`` per box, which yields every pair closer than ``dhat + skin`` (two boxes
inflated by ``r`` overlap when the gap is below ``2 r``), with ``delta = dhat + skin`` above.
While no vertex has moved by more than ``skin / 2`` (plain, not minimum-image, displacement:
re-wrapping a particle forces a rebuild) and the box is unchanged, every point of a vertex or an
edge moved by at most ``skin / 2`` (edge points are convex combinations of their ends), so a
pair now closer than ``dhat`` was closer than ``dhat + skin`` at the reference, so its image was
ghosted (the completeness argument at the reference) and it is in the candidate list: both
stale lists are complete. :meth:`PeriodicBarrier.update` rebuilds only otherwise.

Self-contact
------------
Same-particle pairs of the same image are kept unless ``v`` is within ``m`` ring positions of
either end of ``e`` (``m = 0`` would exclude just the edges at ``v``), with the fixed width

    m = ceil(pi * dhat / (2 h_min)),        h_min = the shortest DRY surface edge.

It is applied in C++ as ``mesh.can_collide``, a ``make_sparse_filter`` blocking vertex pairs
``(v, u)`` of one ring at ring distance ``1..m+1`` (an edge–vertex pair is blocked iff both
``(v, e0)`` and ``(v, e1)`` are, i.e. iff the nearer end is within ``m``), AND-ed with
``make_static_obstacle_filter`` (ghost–ghost pairs are never needed).
*Why this m.* Take the vertices of a ring on a circle of radius ``R`` (a free particle, swollen
isotropically by any stretch ``>= 1``, so each edge ``h_i >= h_min`` and subtends ``alpha_i``
with ``R alpha_i >= h_i``), each edge subtending at most ``pi/2``. For an edge ``e`` with both ends
within a half-turn ``Theta <= pi`` of ``v``, the inscribed angle at its nearer end is obtuse, so
the closest point of ``e`` is that end, at chord ``2 R sin(Theta/2) >= (2/pi) R Theta`` (Jordan),
and ``R Theta >= (m + 1) h_min`` if the end is ``m + 1`` or more positions away; so
``d >= (2/pi)(m + 1) h_min > dhat``. An edge straddling the antipode of ``v`` has both ends at
``x <= 0`` in a frame with ``v = (R, 0)``, so ``d >= R``. A straight surface (``R -> inf``) gives
``d >= (m + 1) h_min``. So a free particle has zero contact energy for every
``dhat < R_dry`` (the supported range; a test checks ``dhat`` up to ``0.9 R_dry``, about seven
mean dry spacings, on a jittered 48-gon); real folds, where the ring comes back within ``dhat``
of itself more than ``m`` positions away, are kept. On a compressed particle the rule is no
proof; a fold tighter than ``m`` spacings (a kink at the scale of ``dhat``) is not repelled.

Continuous collision detection and intersections
-------------------------------------------------
Both use a mesh without the ring filter (only the ghost–ghost one), so no crossing is allowed
anywhere, also between vertices the barrier ignores. ``max_step`` reuses the current ghosts when
the whole step stays within ``(dhat + skin)/2`` of the reference, else it ghosts the swept edge
boxes, halving steps too long for the cell. ipctk's time of impact is conservative but tight
(a probe: head-on over a gap 1, ``alpha |dx| = 0.9999``), so the caller keeps its own margin.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import ipctk
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from hydrogel_dolfinx.periodic import validate_box

__all__ = [
    "BarrierLaw",
    "DistanceBarrier",
    "PeriodicBarrier",
    "barrier",
    "exclusion_width",
    "periodic_images",
    "point_edge_distance",
    "ring_edges",
    "serial_ipctk",
    "vertex_weights",
]

# one ipctk (TBB) thread in this process, from before its first parallel call: a worker thread
# must never exist to take a task that calls back into Python (module docstring)
ipctk.set_num_threads(1)

# the eight lattice shifts of the ghost images, s != (0, 0)
_SHIFTS = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)])


@dataclass(frozen=True)
class BarrierLaw:
    """Barrier activation distance ``dhat`` (dry length units) and stiffness ``kappa``."""

    dhat: float
    stiffness: float

    def __post_init__(self) -> None:
        labels = {"dhat": "barrier distance dhat", "stiffness": "barrier stiffness"}
        for name, label in labels.items():
            raw = getattr(self, name)
            try:
                value = float(raw)
            except (TypeError, ValueError):
                value = math.nan
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{label} must be > 0, got {raw}")
            object.__setattr__(self, name, value)


def barrier(
    d: ArrayLike, dhat: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(b, b', b'')`` of ``b(d) = -(d - dhat)^2 ln(d/dhat)`` for ``d < dhat``, zero beyond."""
    d = np.asarray(d, dtype=np.float64)
    inside = d < dhat
    ds = np.where(inside, d, dhat)
    u = ds - dhat
    with np.errstate(divide="ignore", invalid="ignore"):
        lg = np.log(ds / dhat)
        b = -u * u * lg
        db = -2.0 * u * lg - u * u / ds
        d2b = -2.0 * lg - 4.0 * u / ds + u * u / (ds * ds)
    return tuple(np.where(inside, f, 0.0) for f in (b, db, d2b))  # type: ignore[return-value]


class DistanceBarrier(ipctk.Barrier):
    """``bt(s, shat) = b(sqrt(s), sqrt(shat))``: the model barrier on the distance, fed the
    squared distance ``s`` by ipctk. Evaluate only inside :func:`serial_ipctk`."""

    def __call__(self, s: float, shat: float) -> float:
        if s >= shat:
            return 0.0
        if s <= 0.0:
            return math.inf
        d, dh = math.sqrt(s), math.sqrt(shat)
        return -(d - dh) ** 2 * math.log(d / dh)

    def first_derivative(self, s: float, shat: float) -> float:
        if s >= shat:
            return 0.0
        if s <= 0.0:
            return -math.inf
        d, dh = math.sqrt(s), math.sqrt(shat)
        u = d - dh
        return (-2.0 * u * math.log(d / dh) - u * u / d) / (2.0 * d)

    def second_derivative(self, s: float, shat: float) -> float:
        if s >= shat:
            return 0.0
        if s <= 0.0:
            return math.inf
        d, dh = math.sqrt(s), math.sqrt(shat)
        u, lg = d - dh, math.log(d / dh)
        db = -2.0 * u * lg - u * u / d
        d2b = -2.0 * lg - 4.0 * u / d + u * u / s
        return (d2b - db / d) / (4.0 * s)

    def units(self, shat: float) -> float:
        # only used by use_physical_barrier=True, which this module does not use
        return shat


@contextmanager
def serial_ipctk() -> Iterator[None]:
    """Evaluate on one ipctk thread: a TBB worker would deadlock on a Python callback's GIL.
    The count stays one afterwards (module docstring: restoring it let workers back in)."""
    if ipctk.get_num_threads() != 1:
        ipctk.set_num_threads(1)
    yield


def ring_edges(rings: Sequence[ArrayLike], n: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Edges ``(ring[j], ring[j+1 mod len])`` ring after ring, shape (n_e, 2), and each vertex's
    ring index; ValueError unless every vertex ``0..n-1`` is in exactly one ring of >= 3."""
    rings = [np.asarray(r, dtype=np.int64).reshape(-1) for r in rings]
    for k, r in enumerate(rings):
        if r.size < 3:
            raise ValueError(f"rings[{k}] has {r.size} vertices; a ring needs >= 3")
    flat = np.concatenate(rings) if rings else np.zeros(0, np.int64)
    if flat.size != n or not np.array_equal(np.sort(flat), np.arange(n)):
        raise ValueError(f"rings must hold every vertex 0..{n - 1} exactly once")
    edges = np.concatenate([np.c_[r, np.roll(r, -1)] for r in rings]) if rings else flat
    ring_of = np.empty(n, np.int64)
    ring_of[flat] = np.repeat(np.arange(len(rings)), [r.size for r in rings])
    return edges.reshape(-1, 2), ring_of


def vertex_weights(rest: ArrayLike, edges: ArrayLike) -> NDArray[np.float64]:
    """``w_v``: half the summed rest lengths of the edges at each vertex (ipctk's barycentric
    vertex area of a 2D curve)."""
    rest = np.asarray(rest, dtype=np.float64)
    edges = np.asarray(edges, dtype=np.int64)
    length = np.linalg.norm(rest[edges[:, 1]] - rest[edges[:, 0]], axis=1)
    n = rest.shape[0]
    return 0.5 * (np.bincount(edges[:, 0], length, n) + np.bincount(edges[:, 1], length, n))


def exclusion_width(dhat: float, h_min: float) -> int:
    """Self-contact exclusion ``m = ceil(pi dhat / (2 h_min))`` (see the module docstring)."""
    return int(math.ceil(math.pi * dhat / (2.0 * h_min)))


def _exclusion_filter(rings: Sequence[NDArray[np.int64]], m: int, n: int) -> ipctk.CollisionFilter:
    """C++ filter blocking same-ring vertex pairs at ring distance 1..m+1 and ghost pairs."""
    keys: dict[tuple[int, int], bool] = {}
    for r in rings:
        size = r.size
        step = np.arange(1, min(m + 1, size // 2) + 1)
        i = np.repeat(r, step.size)
        j = r[(np.repeat(np.arange(size), step.size) + np.tile(step, size)) % size]
        pairs = np.unique(np.sort(np.c_[i, j], axis=1), axis=0)
        keys.update(dict.fromkeys(map(tuple, pairs.tolist()), False))
    return ipctk.make_sparse_filter(keys, True) & ipctk.make_static_obstacle_filter(n)


def point_edge_distance(p: ArrayLike, a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Distance from points ``p`` to segments ``[a, b]`` (all (M, 2)), vectorised."""
    p, a, b = (np.asarray(z, dtype=np.float64) for z in (p, a, b))
    ab = b - a
    t = np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    q = a + np.clip(t, 0.0, 1.0)[:, None] * ab
    return np.linalg.norm(p - q, axis=1)


def periodic_images(
    y: NDArray[np.float64],
    edges: NDArray[np.int64],
    box: NDArray[np.float64],
    delta: float,
    y1: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Ghost images of the originals ``y`` within ``reach = ext + delta`` of the cell.

    Returns ``map`` (Nc,), ``img`` (Nc, 2) int lattice shifts, collision ``edges`` (Ec, 2) and
    each collision edge's original edge (Ec,). Originals come first (``map[:n] = arange(n)``,
    edges ``[:n_e]`` original). With ``y1`` the boxes sweep ``y -> y1`` (for CCD).
    """
    pts = y if y1 is None else np.concatenate([y, y1])
    ext = np.maximum(0.0, np.maximum(-pts.min(axis=0), pts.max(axis=0) - box))
    if np.any(2.0 * ext + delta >= box):
        raise ValueError(
            f"box {box.tolist()} too small: particles stick out by {ext.tolist()} and the search "
            f"distance is {delta}; need 2 ext + delta < L per axis"
        )
    reach = ext + delta
    ends = [y[edges[:, 0]], y[edges[:, 1]]] + ([] if y1 is None else [y1[edges[:, 0]],
                                                                      y1[edges[:, 1]]])
    lo, hi = np.minimum.reduce(ends), np.maximum.reduce(ends)
    n = y.shape[0]
    maps, imgs = [np.arange(n)], [np.zeros((n, 2), np.int64)]
    cedges, origin = [edges], [np.arange(edges.shape[0])]
    for s in _SHIFTS:
        off = s * box
        sel = np.flatnonzero(np.all((lo + off <= box + reach) & (hi + off >= -reach), axis=1))
        if sel.size == 0:
            continue
        verts, inv = np.unique(edges[sel], return_inverse=True)
        cedges.append(sum(m.size for m in maps) + inv.reshape(-1, 2))
        maps.append(verts)
        imgs.append(np.broadcast_to(s, (verts.size, 2)))
        origin.append(sel)
    return (np.concatenate(maps), np.concatenate(imgs), np.concatenate(cedges),
            np.concatenate(origin))


def _as_points(x: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    x = np.asarray(x, dtype=np.float64)
    if x.shape != (n, 2) or not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be a finite array of shape ({n}, 2), got {x.shape}")
    return x


def _collision_mesh(
    rest: NDArray[np.float64], edges: NDArray[np.int64], can_collide: ipctk.CollisionFilter
) -> ipctk.CollisionMesh:
    mesh = ipctk.CollisionMesh(np.asfortranarray(rest), np.asfortranarray(edges, np.int32))
    mesh.can_collide = can_collide
    return mesh


def _set_vertex_areas(mesh: ipctk.CollisionMesh, w: NDArray[np.float64], n: int) -> None:
    """Give the collision mesh the weights ``w`` as its vertex areas. ipctk 1.6.0 has no
    setter: it computes the areas from the rest edges, which for the ``n`` originals (every
    collision's vertex is one) is ``w`` itself, so there it is checked instead of set."""
    try:
        mesh.vertex_areas = w
    except AttributeError:
        own = np.asarray(mesh.vertex_areas)[:n]
        if not np.allclose(own, w[:n], rtol=1e-12, atol=0.0):
            raise RuntimeError("ipctk's vertex areas differ from the barrier's weights "
                               f"(largest difference {np.max(np.abs(own - w[:n])):.3g})"
                               ) from None


class PeriodicBarrier:
    """The barrier energy of the module docstring for surface rings in a periodic cell.

    ``rest`` (n, 2) dry surface positions, ``rings`` one index array per particle (ring order),
    ``owner`` (n,) particle label of each vertex (constant on a ring), ``law`` the barrier law,
    ``skin >= 0`` the candidate-list skin. Call :meth:`update` with the unwrapped positions and
    the box before :meth:`energy`, :meth:`gradient`, :meth:`hessian` and the queries. An
    intersecting state has a finite energy: guard steps with :meth:`max_step` and states with
    :meth:`intersecting`.
    """

    def __init__(
        self,
        rest: ArrayLike,
        rings: Sequence[ArrayLike],
        owner: ArrayLike,
        law: BarrierLaw,
        *,
        skin: float,
    ) -> None:
        if len(rings) == 0:
            raise ValueError("rings must hold at least one ring")
        rest = np.asarray(rest, dtype=np.float64)
        if rest.ndim != 2 or rest.shape[1] != 2 or not np.all(np.isfinite(rest)):
            raise ValueError(f"rest must be a finite array of shape (n, 2), got {rest.shape}")
        n = rest.shape[0]
        self.edges, ring_of = ring_edges(rings, n)
        self.owner = np.asarray(owner).reshape(-1)
        if self.owner.shape != (n,):
            raise ValueError(f"owner must have length {n}, got shape {self.owner.shape}")
        label = self.owner[[int(np.asarray(r).reshape(-1)[0]) for r in rings]]
        if np.any(self.owner != label[ring_of]) or np.unique(label).size != label.size:
            raise ValueError("owner must be constant on each ring and distinct between rings")
        if not isinstance(law, BarrierLaw):
            raise ValueError(f"law must be a BarrierLaw, got {type(law).__name__}")
        skin = float(skin)
        if not (math.isfinite(skin) and skin >= 0):
            raise ValueError(f"skin must be >= 0, got {skin}")
        length = np.linalg.norm(rest[self.edges[:, 1]] - rest[self.edges[:, 0]], axis=1)
        if length.min() <= 0:
            raise ValueError("rest has coincident neighbouring vertices (zero edge length)")
        self.rest, self.law, self.skin, self.n = rest, law, skin, n
        self._ring_of = ring_of
        self.weights = vertex_weights(rest, self.edges)
        self.reach = self._reach(length)
        self.exclusion = exclusion_width(self.reach, float(length.min()))
        rings_ = [np.asarray(r, dtype=np.int64).reshape(-1) for r in rings]
        self._filter = _exclusion_filter(rings_, self.exclusion, n)
        self._ccd_filter = ipctk.make_static_obstacle_filter(n)
        self._barrier = DistanceBarrier()  # must outlive the potential (pybind11 trampoline)
        self._potential = ipctk.BarrierPotential(self._barrier, law.dhat, 2.0 * law.stiffness)
        self.rebuilds = 0
        self._ref: NDArray[np.float64] | None = None
        self._box = np.zeros(2)
        self._x: NDArray[np.float64] | None = None

    def _reach(self, length: NDArray[np.float64]) -> float:
        """Farthest a vertex can be from an edge (segment) and still feel it: dhat here."""
        return self.law.dhat

    # ------------------------------------------------------------------ rebuild / update

    def _moved(self, yc: NDArray[np.float64]) -> bool:
        """Has a collision vertex at ``yc`` (an original or an image, so a change of the cell
        counts too) moved by more than ``skin/2`` since the build?"""
        dy = yc - self._yc_ref
        return bool(np.einsum("ij,ij->i", dy, dy).max(initial=0.0) > 0.25 * self.skin**2)

    def _rebuild(self, x: NDArray[np.float64], box: NDArray[np.float64]) -> None:
        """Per-particle lattice shifts, ghost images, collision mesh and filtered candidates."""
        self._lattice = self._cells(x, box)
        y = x + self._lattice * box
        delta = self.reach + self.skin
        self._map, self._img, self._cedges, self._origin = periodic_images(
            y, self.edges, box, delta
        )
        self._mesh = _collision_mesh(self.rest[self._map] + self._img * box, self._cedges,
                                     self._filter)
        _set_vertex_areas(self._mesh, self.weights[self._map], self.n)
        self._ccd_mesh = _collision_mesh(self._mesh.rest_positions, self._cedges,
                                         self._ccd_filter)
        yc = self._collision_positions(y, box)
        self._yc_ref = yc.copy()
        cand = ipctk.Candidates()
        cand.build(self._mesh, yc, 0.5 * delta)
        ev = cand.ev_candidates
        ids = np.array([(c.edge_id, c.vertex_id) for c in ev], dtype=np.int64).reshape(-1, 2)
        # originals only (each physical pair once), in a fixed order: the parallel broad
        # phase returns them in a run-dependent order, which would change sums in the last bit
        keep = np.flatnonzero(ids[:, 1] < self.n)
        keep = keep[np.lexsort((ids[keep, 0], ids[keep, 1]))]
        cand.ev_candidates = [ev[i] for i in keep]
        self._cand, self._ce, self._cv = cand, ids[keep, 0], ids[keep, 1]
        self._pair_edge = self._cedges[self._ce]  # (P, 2) collision vertices of each edge
        self._ref, self._box = x.copy(), box.copy()
        self._pairs = self._coupling()
        self.rebuilds += 1

    def _cells(self, x: NDArray[np.float64], box: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-vertex lattice shift (whole cells) putting each particle's centroid in [0, L)."""
        k = self._ring_of
        centroid = np.stack([np.bincount(k, x[:, c]) / np.bincount(k) for c in range(2)], 1)
        return -np.floor(centroid / box)[k]

    def _collision_positions(
        self, y: NDArray[np.float64], box: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        return np.asfortranarray(y[self._map] + self._img * box)

    def _collision_gradient(self) -> NDArray[np.float64]:
        with serial_ipctk():
            gc = self._potential.gradient(self._collisions, self._mesh, self._yc)
        return np.asarray(gc).reshape(-1, 2)

    def _coupling(self) -> NDArray[np.int64]:
        a, b = self._map[self._pair_edge].T
        v = self._cv
        pairs = np.sort(np.concatenate([np.c_[v, a], np.c_[v, b], np.c_[a, b]]), axis=1)
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        # unique rows, sorted, through one integer key (np.unique(axis=0) is ~20× slower)
        key = np.unique(pairs[:, 0] * self.n + pairs[:, 1])
        return np.c_[key // self.n, key % self.n].reshape(-1, 2)

    def update(self, x: ArrayLike, box: ArrayLike, rebuild: bool = False) -> None:
        """Set the current unwrapped positions ``x`` (n, 2) and cell ``box``; rebuild the ghosts
        and candidates if ``rebuild``, before the first build, or once a collision vertex has
        moved by more than ``skin/2`` since the last (:meth:`_moved`), then build the collision set
        at ``x``."""
        x = _as_points(x, self.n, "x")
        box = validate_box(box)
        yc = None if self._ref is None else self._collision_positions(x + self._lattice * box,
                                                                      box)
        if rebuild or yc is None or self._moved(yc):
            self._rebuild(x, box)
            yc = self._collision_positions(x + self._lattice * box, box)
        self._x = x.copy()
        self._yc = yc
        self._built = None  # the collision set, made when a derivative needs it
        self._dist = self._distances()

    def _distances(self) -> NDArray[np.float64]:
        """Each candidate pair's distance at the current :attr:`_yc`."""
        yc, edge = self._yc, self._pair_edge
        return point_edge_distance(yc[self._cv], yc[edge[:, 0]], yc[edge[:, 1]])

    def _check(self) -> None:
        if self._x is None:
            raise RuntimeError("call update(x, box) first")

    @property
    def _collisions(self) -> ipctk.NormalCollisions:
        if self._built is None:
            self._built = ipctk.NormalCollisions()
            self._built.use_area_weighting = True
            self._built.collision_set_type = ipctk.NormalCollisions.IPC
            with serial_ipctk():  # in candidate order: the same set, in the same order
                self._built.build(self._cand, self._mesh, self._yc, self.law.dhat)
        return self._built

    # ------------------------------------------------------------------ energy and derivatives

    def energy(self) -> float:
        """The energy of the module docstring at the last :meth:`update`: the candidates'
        distances summed directly, which is what ipctk's potential sums over its collision set
        (merged vertex–vertex pairs included) without a Python call per pair."""
        self._check()
        w = self.weights[self._map[self._cv]]
        return self.law.stiffness * float(w @ barrier(self._dist, self.law.dhat)[0])

    def gradient(self) -> NDArray[np.float64]:
        """``dE/dx`` (n, 2) in the original numbering: ``g = D^T g_c``."""
        self._check()
        gc = self._collision_gradient()
        return np.stack([np.bincount(self._map, gc[:, c], self.n) for c in range(2)], axis=1)

    def hessian(self) -> sp.csr_matrix:
        """Exact ``d2E/dx2`` (2n, 2n), interleaved dofs ``2 i + c``: ``H = D^T H_c D``."""
        self._check()
        with serial_ipctk():
            hc = self._potential.hessian(
                self._collisions, self._mesh, self._yc, ipctk.PSDProjectionMethod.NONE
            )
        hc = sp.coo_matrix(hc)
        rows = 2 * self._map[hc.row // 2] + hc.row % 2
        cols = 2 * self._map[hc.col // 2] + hc.col % 2
        return sp.csr_matrix((hc.data, (rows, cols)), shape=(2 * self.n, 2 * self.n))

    def hessian_pattern(self) -> int | None:
        """A token that stays the same while :meth:`hessian`'s CSR pattern does (None: it
        follows the collision set, rebuilt at every update)."""
        return None

    def virial(self) -> NDArray[np.float64]:
        """``sum_c y_c (x) dE/dy_c`` over the collision vertices (images at their own
        positions): translation invariant per collision, so it is the virial of the contact
        forces (an energy; over an area, the stress the contact layer carries)."""
        self._check()
        return np.einsum("ci,cj->ij", np.asarray(self._yc), self._collision_gradient())

    def coupling_pairs(self) -> NDArray[np.int64]:
        """Original vertex pairs ``(i, j)``, ``i < j``, the Hessian can couple until the next
        rebuild (vertex with both ends of each candidate edge, and the two ends)."""
        self._check()
        return self._pairs.copy()

    # ------------------------------------------------------------------ queries

    def _active(self) -> NDArray[np.bool_]:
        self._check()
        return self._dist < self.law.dhat

    def active_pairs(self) -> NDArray[np.int64]:
        """(K, 2) ``(vertex, edge)`` pairs with ``d < dhat``; ``edge`` indexes :attr:`edges`."""
        act = self._active()
        return np.c_[self._cv[act], self._origin[self._ce[act]]]

    def active_distances(self) -> NDArray[np.float64]:
        """Distances ``d`` of :meth:`active_pairs`, same order."""
        return self._dist[self._active()].copy()

    def min_distance(self) -> float:
        """Smallest vertex–edge distance among active pairs (not squared); ``inf`` if none."""
        return float(self._dist[self._active()].min(initial=math.inf))

    def contacts(self) -> set[tuple[int, int]]:
        """Owner pairs ``(k, l)``, ``k <= l``, with an active pair between different particles;
        ``(k, k)``: particle ``k`` touches its own periodic image (a cell under ~2 diameters)."""
        act = self._active()
        ko = self.owner[self._cv[act]]
        lo = self.owner[self.edges[self._origin[self._ce[act]], 0]]
        cross = (ko != lo) | (self._ce[act] >= self.edges.shape[0])
        pairs = np.sort(np.c_[ko, lo][cross], axis=1)
        return {(int(a), int(b)) for a, b in pairs}

    def nearest_partner(self) -> NDArray[np.int64]:
        """Per original vertex the owner of the nearest edge of *another* particle among the
        active pairs (``d < dhat``), else -1: the facet partner rule on the contact itself."""
        act = self._active()
        v, d = self._cv[act], self._dist[act]
        other = self.owner[self.edges[self._origin[self._ce[act]], 0]]
        keep = self.owner[v] != other
        v, d, other = v[keep], d[keep], other[keep]
        partner = np.full(self.n, -1, dtype=np.int64)
        order = np.lexsort((d, v))  # per vertex nearest first; ties keep candidate order
        first = np.ones(order.size, dtype=bool)
        first[1:] = v[order[1:]] != v[order[:-1]]
        partner[v[order[first]]] = other[order[first]]
        return partner

    def self_contacts(self) -> int:
        """Number of active same-particle, same-image pairs (folds of a surface)."""
        act = self._active()
        ce = self._ce[act]
        same = self.owner[self._cv[act]] == self.owner[self.edges[self._origin[ce], 0]]
        return int(np.count_nonzero(same & (ce < self.edges.shape[0])))

    def intersecting(self) -> bool:
        """Do any two surface edges (any particles, images included) cross at the current x?"""
        self._check()
        return bool(ipctk.has_intersections(self._ccd_mesh, self._yc))

    def inadmissible(self) -> str | None:
        """Why the current state is outside the model's domain (crossing edges), or None."""
        return "particle surfaces intersect" if self.intersecting() else None

    def max_step(self, dx: ArrayLike) -> float:
        """Largest ``alpha`` in [0, 1] with ``x + a dx`` intersection-free for all ``a <= alpha``
        (ipctk's conservative time of impact on the ghosted mesh; images move with originals).

        If every vertex stays within ``(dhat + skin)/2`` of its reference over the step, the
        current ghost set covers the trajectory (any pair meeting on it was closer than
        ``dhat + skin`` at the reference); otherwise :meth:`_swept_step` ghosts the swept boxes.
        """
        self._check()
        dx = _as_points(dx, self.n, "dx")
        far = max(np.linalg.norm(z - self._ref, axis=1).max(initial=0.0)
                  for z in (self._x, self._x + dx))
        if far > 0.5 * (self.reach + self.skin):
            return self._swept_step(self._x, dx, self._box)
        y1 = self._x + dx + self._lattice * self._box
        z1 = self._collision_positions(y1, self._box)
        return float(ipctk.compute_collision_free_stepsize(self._ccd_mesh, self._yc, z1))

    def _swept_step(
        self, x: NDArray[np.float64], dx: NDArray[np.float64], box: NDArray[np.float64],
        depth: int = 0,
    ) -> float:
        """CCD of ``x -> x + dx`` on ghosts of the swept edge boxes (search distance dhat),
        particles centred by their mid-step centroid; a step too long for the cell is halved:
        ``alpha = alpha_1 / 2`` if the first half hits, else ``1/2 + alpha_2 / 2``."""
        y0 = x + self._cells(x + 0.5 * dx, box) * box
        try:
            cmap, img, cedges, _ = periodic_images(y0, self.edges, box, self.reach, y0 + dx)
        except ValueError:
            if depth >= 20:
                raise
            a = self._swept_step(x, 0.5 * dx, box, depth + 1)
            if a < 1.0:
                return 0.5 * a
            return 0.5 + 0.5 * self._swept_step(x + 0.5 * dx, 0.5 * dx, box, depth + 1)
        mesh = _collision_mesh(self.rest[cmap] + img * box, cedges, self._ccd_filter)
        z0 = np.asfortranarray(y0[cmap] + img * box)
        z1 = np.asfortranarray(y0[cmap] + dx[cmap] + img * box)
        return float(ipctk.compute_collision_free_stepsize(mesh, z0, z1))
