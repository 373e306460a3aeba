r"""The point–edge barrier without the double count: a partition of unity over the edges.

Why
---
The plain pair sum of :mod:`~hydrogel_dolfinx.contact.barrier` adds ``b(d(v, e))`` over every
edge ``e`` near a vertex ``v``. Two edges sharing a node ``u`` both measure ``|v - u|`` when
``v``'s closest point is ``u``, so a vertex sliding at a fixed gap over a flat surface feels up
to 2.6 × the energy above a node: a ripple whose tangential force is a friction of the
discretisation, 0.14–0.31 of the normal force in registry for every dhat and h
(``benchmarks/contact_friction.py``). Here each vertex sees every nearby edge with a weight,
and the weights of the edges of a surface add up to one:

    E = kappa sum_v w_v sum_e omega_e(v) b(d_e(v)),
    d_e(v)     = n_e · (v - a)                   signed distance to the LINE of e = (a, b),
                                                 n_e the outward unit normal,
    omega_e(v) = psi(s / delta_a) psi(s' / delta_b),
    s = t_e · (v - a),  s' = t_e · (b - v)       (arc coordinates from either end, t_e = e/|e|),

with ``b``, ``w_v`` and ``kappa`` of the plain law, and ``psi`` the C^2 quintic step from 0 at
-1 to 1 at +1 with ``psi(x) + psi(-x) = 1``. ``delta_u`` is a half-width per NODE (the same on
both edges at ``u``), so on a straight surface the two ramps at ``u`` cross-fade exactly:
``sum_e omega_e = 1`` and ``d_e = gap`` for every edge, whatever the spacing or the registry.
**A flat surface is frictionless**, at every mesh and dhat: the energy of a vertex at gap
``g`` is ``w kappa b(g)`` at any lateral position. On a curved surface the lines deviate from
the polygon by ``O(delta theta)`` inside a ramp (``theta`` the turn of the surface at a node),
``O(h^2)`` once ``delta`` is tied to the mesh. What that leaves on a curved polygon
(``benchmarks/contact_friction.py``, "Curved surfaces"): above a convex node the weights add
up to less than one where ``gap × theta`` is not small against ``delta``, and once the gap is
not large against the polygon's sagitta the gap itself alternates between nodes and edges;
both resist sliding (up to 0.02 of the normal force for dhat <= 0.03 at h = 0.07, in
registry). ``E`` is C^2 (``psi``, ``b`` and the line
distance are), so Newton sees no kink at any closest-feature change.

The ramp half-width is ``delta_u = min(ramp · dhat, 0.25 × the shorter dry edge at u)``:
inside dhat so that the law tends to the sharp point–edge contact with dhat, and at most a
quarter edge so that the two ramps of an edge never overlap while edges keep half their dry
length (checked at every state; a shorter edge makes the state inadmissible, named as such).

Admissibility beyond intersections
----------------------------------
Within a ramp past a CONVEX node (the surface turning away from ``v``), the line of an edge
runs outside the particle: between it and the next edge lies a wedge of depth at most
``delta tan theta``. A vertex entering it would cross ``d_e = 0`` with ``omega_e > 0``, where
the barrier is infinite; a state with such a pair (another particle's or an image's vertex in
the ramp window and less than ``delta`` behind the line: the whole wedge while the surface
turns by less than 45° at a node) is therefore inadmissible, like an intersecting one, so line
searches never step over it. (Deeper behind the line lies the particle itself, or, at a corner
sharper than 45°, the outside beyond its next edge.) The wedge is an ``O(delta theta)``
exclusion zone around convex corners, of the order of the polygon's own geometric error.
The collision-free step (ipctk's CCD) knows only the polygon, so a Newton step may end in a
wedge; the line search then meets an infinite energy at its first trial. With ``WEDGE_STEP``
:meth:`~SmoothPeriodicBarrier.max_step` also stops where a vertex would cross the line of a
candidate edge inside its ramp window, and with ``ACTIVATION`` where a pair beyond dhat would
come closer than that fraction of dhat in one step (a contact the Newton model does not yet
see). Both are off: replayed steps near jamming do not get cheaper with them
(``benchmarks/newton_trace.py``).
Pairs of a particle with its own surface (self-contact) are only counted where ``d_e > 0``:
behind its own lines lie its own vertices beyond the exclusion width, which are not contacts.

Candidates, images and the skin rule are the plain kernel's with the search distance
``reach = sqrt(dhat^2 + max delta^2)`` in place of dhat: a vertex with ``omega_e > 0`` and
``|d_e| < dhat`` lies within ``reach`` of the segment. Continuous collision detection and the
intersection test are ipctk's, unchanged; the energy and its derivatives are computed here,
since ipctk has no such law.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from hydrogel_dolfinx.contact.barrier import PeriodicBarrier, barrier
from hydrogel_dolfinx.contact.sparse_sum import CsrSum

__all__ = ["RAMP", "SmoothPeriodicBarrier", "first_root", "line_partition_terms", "project_psd",
           "ramp"]

RAMP = 0.5  # ramp half-width over dhat (before the quarter-edge bound)
# optional step limits beyond the collision-free step (module docstring; off: measured in
# benchmarks/newton_trace.py, not adopted): stop at the wedge; bring a pair now beyond dhat no
# closer than ACTIVATION × dhat
WEDGE_STEP = False
ACTIVATION: float | None = None

# (v, a, b) -> (r, e) = (v - a, b - a), dofs (vx, vy, ax, ay, bx, by) -> (rx, ry, ex, ey)
_M = np.array([[1, 0, -1, 0, 0, 0], [0, 1, 0, -1, 0, 0],
               [0, 0, -1, 0, 1, 0], [0, 0, 0, -1, 0, 1]], dtype=np.float64)
# entry (i, j) of Mᵀ H M as signed terms H[k, l], k outer and l inner: the order in which
# einsum("ki,pkl,lj->pij") adds them (bit for bit; test_smooth_barrier), without its products
# by the zeros of M
_MTM = [[[(int(_M[k, i] * _M[m, j]), k, m) for k in range(4) for m in range(4)
          if _M[k, i] * _M[m, j] != 0] for j in range(6)] for i in range(6)]


def _to_dofs(H: NDArray[np.float64]) -> NDArray[np.float64]:
    """``Mᵀ H M`` for (P, 4, 4) blocks in (rx, ry, ex, ey): (P, 6, 6) in (v, a, b)."""
    out = np.empty((H.shape[0], 6, 6))
    for i, row in enumerate(_MTM):
        for j, terms in enumerate(row):
            acc = np.zeros(H.shape[0])
            for sign, k, m in terms:
                acc = acc + H[:, k, m] if sign > 0 else acc - H[:, k, m]
            out[:, i, j] = acc
    return out


def ramp(x: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """``(psi, psi', psi'')`` of the C^2 step: 0 for x <= -1, 1 for x >= 1,
    ``psi = 6y^5 - 15y^4 + 10y^3`` with ``y = (x + 1)/2``; ``psi(x) + psi(-x) = 1``."""
    y = np.clip(0.5 * (np.asarray(x, dtype=np.float64) + 1.0), 0.0, 1.0)
    y2 = y * y
    psi = y2 * y * (10.0 + y * (6.0 * y - 15.0))
    dpsi = 15.0 * y2 * (1.0 - y) ** 2  # d/dx = (1/2) d/dy
    d2psi = 15.0 * y * (1.0 - y) * (1.0 - 2.0 * y)  # (1/4) d2/dy2
    return psi, dpsi, d2psi


def _quotient(u, gu, hu, L, gL, hL):
    """Gradient and Hessian of ``u / L`` from those of ``u`` and ``L`` (batched)."""
    g = gu / L[:, None] - (u / L**2)[:, None] * gL
    outer = np.einsum("pi,pj->pij", gu, gL)
    h = (hu / L[:, None, None] - (outer + outer.transpose(0, 2, 1)) / (L**2)[:, None, None]
         - (u / L**2)[:, None, None] * hL
         + (2.0 * u / L**3)[:, None, None] * np.einsum("pi,pj->pij", gL, gL))
    return g, h


def line_partition_terms(v, a, b, sign, delta_a, delta_b, dhat, order: int = 2):
    """Per-pair ``f = omega b(d)`` of the module docstring, for (P, 2) arrays ``v, a, b``.

    ``sign`` (P,) is +1 for an edge of a counter-clockwise ring, -1 for a clockwise one (so that
    ``d > 0`` outside). Returns ``d`` (signed line distance), ``omega``, ``f`` and, for
    ``order >= 1``, the gradient (P, 6) and for ``order >= 2`` the Hessian (P, 6, 6) of ``f``
    in the dofs ``(vx, vy, ax, ay, bx, by)``. Pairs with ``d <= 0`` or ``omega = 0`` get
    ``f = 0`` (the caller decides whether ``d <= 0`` is admissible).
    """
    r, e = v - a, b - a
    P = r.shape[0]
    L = np.hypot(e[:, 0], e[:, 1])
    c = r[:, 0] * e[:, 1] - r[:, 1] * e[:, 0]
    q = np.einsum("pi,pi->p", r, e)
    d, s = sign * c / L, q / L
    sp_ = L - s
    A = ramp(s / delta_a)
    B = ramp(sp_ / delta_b)
    omega = A[0] * B[0]
    on = (omega > 0) & (d > 0) & (d < dhat)
    bd = barrier(np.where(on, d, dhat), dhat)
    f = np.where(on, omega * bd[0], 0.0)
    out = [d, omega, f]
    if order < 1:
        return tuple(out)
    # f vanishes on a neighbourhood of every pair that is not on (d ≥ dhat, or outside the
    # ramps), and so do its derivatives: they are computed for the active pairs only (about
    # half the candidates near jamming), row by row as for all, and are zero elsewhere
    on_ = np.flatnonzero(on)
    grad, hess = _derivatives(r[on_], e[on_], L[on_], c[on_], q[on_], sign[on_],
                              tuple(t[on_] for t in A), tuple(t[on_] for t in B),
                              tuple(t[on_] for t in bd), delta_a[on_], delta_b[on_], order)
    out.append(np.zeros((P, 6)))
    out[3][on_] = grad
    if order < 2:
        return tuple(out)
    out.append(np.zeros((P, 6, 6)))
    out[4][on_] = hess
    return tuple(out)


def _derivatives(r, e, L, c, q, sign, A, B, bd, delta_a, delta_b, order):
    """Gradient (P, 6) and, for ``order >= 2``, Hessian (P, 6, 6) of ``f`` for active pairs
    (:func:`line_partition_terms`; ``A, B, bd``: the ramps' and the barrier's value and two
    derivatives per pair)."""
    P = r.shape[0]
    omega = A[0] * B[0]
    z = np.zeros(P)
    # first and second derivatives of c, q, L in (rx, ry, ex, ey)
    gc = np.stack([e[:, 1], -e[:, 0], -r[:, 1], r[:, 0]], 1)
    gq = np.stack([e[:, 0], e[:, 1], r[:, 0], r[:, 1]], 1)
    gL = np.stack([z, z, e[:, 0] / L, e[:, 1] / L], 1)
    hc = np.zeros((4, 4))
    hc[0, 3] = hc[3, 0] = 1.0
    hc[1, 2] = hc[2, 1] = -1.0
    hq = np.zeros((4, 4))
    hq[0, 2] = hq[2, 0] = hq[1, 3] = hq[3, 1] = 1.0
    hL = np.zeros((P, 4, 4))
    hL[:, 2:, 2:] = (np.eye(2)[None] / L[:, None, None]
                     - np.einsum("pi,pj->pij", e, e) / (L**3)[:, None, None])
    hc, hq = np.broadcast_to(hc, (P, 4, 4)), np.broadcast_to(hq, (P, 4, 4))
    gs, hs = _quotient(q, gq, hq, L, gL, hL)
    gd, hd = _quotient(sign * c, sign[:, None] * gc, sign[:, None, None] * hc, L, gL, hL)
    gs2, hs2 = gL - gs, hL - hs
    # f = A(s/da) B(s'/db) b(d): derivatives in (s, s', d)
    a1, a2 = A[1] / delta_a, A[2] / delta_a**2
    b1, b2 = B[1] / delta_b, B[2] / delta_b**2
    F = np.stack([a1 * B[0] * bd[0], A[0] * b1 * bd[0], omega * bd[1]], 1)
    J = np.stack([gs, gs2, gd], 1)  # (P, 3, 4)
    grad = np.einsum("pk,pki->pi", F, J) @ _M
    if order < 2:
        return grad, None
    HF = np.empty((P, 3, 3))
    HF[:, 0, 0] = a2 * B[0] * bd[0]
    HF[:, 1, 1] = A[0] * b2 * bd[0]
    HF[:, 2, 2] = omega * bd[2]
    HF[:, 0, 1] = HF[:, 1, 0] = a1 * b1 * bd[0]
    HF[:, 0, 2] = HF[:, 2, 0] = a1 * B[0] * bd[1]
    HF[:, 1, 2] = HF[:, 2, 1] = A[0] * b1 * bd[1]
    H = (np.einsum("pki,pkl,plj->pij", J, HF, J)
         + F[:, 0, None, None] * hs + F[:, 1, None, None] * hs2 + F[:, 2, None, None] * hd)
    return grad, _to_dofs(H)


def project_psd(blocks: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each symmetric block of ``blocks`` (P, m, m) with its negative eigenvalues set to 0:
    the nearest positive semi-definite matrix in the Frobenius norm."""
    w, v = np.linalg.eigh(blocks)
    return np.einsum("pij,pj,pkj->pik", v, np.maximum(w, 0.0), v)


def _orientation(rest: NDArray[np.float64], edges: NDArray[np.int64],
                 ring_of: NDArray[np.int64]) -> NDArray[np.float64]:
    """+1 per edge of a counter-clockwise ring (shoelace area > 0), -1 for a clockwise one."""
    p, q = rest[edges[:, 0]], rest[edges[:, 1]]
    ring = ring_of[edges[:, 0]]
    area = np.bincount(ring, p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0])
    return np.where(area[ring] > 0, 1.0, -1.0)


def _cross(p: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    return p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]


def first_root(c0, c1, c2, upper: float) -> NDArray[np.float64]:
    """Per row the smallest t in (0, upper] with ``c0 + c1 t + c2 t² = 0`` (rows with
    ``c0 > 0``), or ``upper`` where there is none."""
    c0, c1, c2 = (np.asarray(c, dtype=np.float64) for c in (c0, c1, c2))
    t = np.full(c0.shape, float(upper))
    # the two roots without cancellation: w/c2 and c0/w, w = -(c1 + sgn(c1) √disc)/2
    disc = c1**2 - 4.0 * c2 * c0
    real = disc >= 0
    w = -0.5 * (c1 + np.copysign(np.sqrt(np.where(real, disc, 0.0)), c1))
    with np.errstate(divide="ignore", invalid="ignore"):
        for r in (w / c2, c0 / w):
            ok = real & np.isfinite(r) & (r > 0) & (r < t)
            t[ok] = r[ok]
    return t


class SmoothPeriodicBarrier(PeriodicBarrier):
    """:class:`~hydrogel_dolfinx.contact.barrier.PeriodicBarrier` with the partition-of-unity
    energy of the module docstring (same constructor, candidates, images, CCD and queries;
    :meth:`inadmissible` adds the wedge and ramp checks to the intersection test)."""

    def _reach(self, length: NDArray[np.float64]) -> float:
        n = self.rest.shape[0]
        shortest = np.full(n, np.inf)
        np.minimum.at(shortest, self.edges[:, 0], length)
        np.minimum.at(shortest, self.edges[:, 1], length)
        self.delta = np.minimum(RAMP * self.law.dhat, 0.25 * shortest)
        self.sign = _orientation(self.rest, self.edges, self._ring_of)
        return float(np.hypot(self.law.dhat, self.delta.max()))

    def _rebuild(self, x, box) -> None:
        super()._rebuild(x, box)
        self._sum: tuple[int, CsrSum] | None = None  # the Hessian's pattern, when first needed
        # what the pair terms and checks take from the candidates, fixed until the next build
        ends = self._map[self._pair_edge]
        self._pair_sign = self.sign[self._origin[self._ce]]
        self._pair_ramps = (self.delta[ends[:, 0]], self.delta[ends[:, 1]])
        edge_owner = self.owner[self.edges[self._origin[self._ce], 0]]
        self._pair_other = (self.owner[self._cv] != edge_owner) | (self._ce >= self.edges.shape[0])
        self._pair_depth = np.maximum(*self._pair_ramps)
        ends = self._map[self._cedges]
        self._edge_ramps = self.delta[ends[:, 0]] + self.delta[ends[:, 1]]

    def _distances(self):
        self._terms = {}
        return self._pair_terms(0)[0]

    def _pair_terms(self, order: int):
        """The per-pair terms up to ``order`` at the current state (a higher order made
        already holds the lower ones)."""
        for have in range(order, 3):
            if have in self._terms:
                return self._terms[have]
        if order not in self._terms:
            yc, edge = self._yc, self._pair_edge
            self._terms[order] = line_partition_terms(
                yc[self._cv], yc[edge[:, 0]], yc[edge[:, 1]], self._pair_sign,
                *self._pair_ramps, self.law.dhat, order)
        return self._terms[order]

    def _scale(self) -> NDArray[np.float64]:
        return self.law.stiffness * self.weights[self._map[self._cv]]

    def _collision_dofs(self) -> NDArray[np.int64]:
        """(P, 6) collision-mesh dofs of each pair's (v, a, b)."""
        verts = np.c_[self._cv, self._pair_edge]
        return (2 * verts[:, :, None] + np.arange(2)).reshape(-1, 6)

    def energy(self) -> float:
        self._check()
        return float(self._scale() @ self._pair_terms(0)[2])

    def _collision_gradient(self) -> NDArray[np.float64]:
        self._check()
        active = np.flatnonzero(self._active())  # the other pairs' gradients are zero
        g = self._scale()[active, None] * self._pair_terms(1)[3][active]
        nc = self._map.size
        return np.bincount(self._collision_dofs()[active].ravel(), g.ravel(),
                           2 * nc).reshape(-1, 2)

    def hessian(self, project: bool = False) -> sp.csr_matrix:
        """The exact Hessian; ``project``: each pair's 6×6 block projected to positive
        semi-definite (:func:`project_psd`, IPC's convex surrogate; measured in
        ``benchmarks/newton_trace.py``, where it stalls Newton on frictionless slides)."""
        self._check()
        h = self._scale()[:, None, None] * self._pair_terms(2)[4]
        if project:
            h = project_psd(h)
        return self._hessian_sum().matrix(h.ravel())

    def hessian_pattern(self) -> int:
        return self.rebuilds  # every candidate's block, on the candidate list of this build

    def _hessian_sum(self) -> CsrSum:
        """Where each candidate's 6×6 block goes, made once per candidate list. Every
        candidate's block counts, zeros too, so the pattern and the order in which
        duplicates add up depend on the candidates only (runs repeat bit for bit)."""
        if self._sum is None or self._sum[0] != self.rebuilds:
            dofs = self._collision_dofs()
            orig = 2 * self._map[dofs // 2] + dofs % 2
            rows = np.repeat(orig, 6, axis=1).ravel()
            cols = np.tile(orig, (1, 6)).ravel()
            self._sum = (self.rebuilds, CsrSum(rows, cols, (2 * self.n, 2 * self.n)))
        return self._sum[1]

    def _active(self):
        self._check()
        d, omega = self._pair_terms(0)[:2]
        return (omega > 0) & (d > 0) & (d < self.law.dhat)

    def max_step(self, dx) -> float:
        """The collision-free step of the plain kernel; optionally (``WEDGE_STEP``,
        ``ACTIVATION``) also stopped where, for a candidate pair of a vertex and another
        particle's (or an image's) edge inside that edge's ramp window, the line distance
        would fall to 0 (the wedge, module docstring) or, for a pair beyond dhat now, to
        ``ACTIVATION × dhat``. Only the current candidates are checked: a vertex reaching
        another edge's wedge in one step is still caught by :meth:`inadmissible` (the line
        search's infinite energy)."""
        alpha = super().max_step(dx)
        if not WEDGE_STEP and ACTIVATION is None:
            return alpha
        dx = np.asarray(dx, dtype=np.float64).reshape(-1, 2)
        cedge, other = self._pair_edge, self._pair_other
        d, dhat = self._pair_terms(0)[0], self.law.dhat
        beyond = d > dhat
        pick = np.flatnonzero(other & (d > 0) & (beyond if not WEDGE_STEP else True)
                              & (~beyond if ACTIVATION is None else True))
        if pick.size == 0 or alpha <= 0:
            return alpha
        target = np.where(beyond[pick], ACTIVATION or 0.0, 0.0) * dhat
        yc, dz = self._yc, dx[self._map]
        iv, ia, ib = self._cv[pick], cedge[pick, 0], cedge[pick, 1]
        r0, e0 = yc[iv] - yc[ia], yc[ib] - yc[ia]
        dr, de = dz[iv] - dz[ia], dz[ib] - dz[ia]
        sign = self.sign[self._origin[self._ce[pick]]]
        # sign · (r × e)(t) = d(t) L(t): where it first falls to target · L (L the length now,
        # exact for the wedge's target 0)
        length0 = np.linalg.norm(e0, axis=1)
        t = first_root(sign * _cross(r0, e0) - target * length0,
                       sign * (_cross(r0, de) + _cross(dr, e0)), sign * _cross(dr, de), alpha)
        hit = np.flatnonzero(t < alpha)
        if hit.size == 0:
            return alpha
        th = t[hit, None]
        r, e = r0[hit] + th * dr[hit], e0[hit] + th * de[hit]
        length = np.linalg.norm(e, axis=1)
        along = np.einsum("pi,pi->p", r, e) / np.maximum(length, 1e-300)
        ends = self._map[cedge[pick[hit]]]
        window = (along > -self.delta[ends[:, 0]]) & (along < length + self.delta[ends[:, 1]])
        return float(t[hit][window].min(initial=alpha))

    def inadmissible(self) -> str | None:
        """Why the current state is outside the model's domain, or None: crossing edges, a
        vertex in the wedge behind the line of another particle's edge, or an edge shorter
        than its two ramps."""
        reason = super().inadmissible()
        if reason:
            return reason
        d, omega = self._pair_terms(0)[:2]
        if np.any(self._pair_other & (omega > 0) & (d <= 0) & (d > -self._pair_depth)):
            return "a surface vertex entered the wedge behind another particle's edge"
        yc, e = self._yc, self._cedges
        length = np.linalg.norm(yc[e[:, 1]] - yc[e[:, 0]], axis=1)
        if np.any(length < self._edge_ramps):
            return "a surface edge is shorter than its two contact ramps"
        return None
