r"""Facet network of a packing of deformable particles and its kinematics (pure numpy).

Input is the surface of every particle as a ring of nodes: ``x (N, 2)`` current positions,
``owner (N,)`` particle index per node, ``rings[k]`` the node indices of particle ``k`` in ccw
boundary order (:func:`hydrogel_dolfinx.contact.surface.surface_rings`). A particle's own nodes are
never wrapped apart, but different particles may sit in different periodic images, so every
separation *between* particles goes through the minimum image ``mi`` of the rectangular cell.

Contact partner of node ``i`` (:func:`contact_partner`): the particle of the nearest node of
another particle if that distance is ``< rc``, else ``-1`` (the barrier contacts use ``rc`` =
dhat + the longest edge and keep only particles that touch). On the ring of particle ``k`` a
maximal cyclic run of nodes with the same partner ``l >= 0`` is ``k``'s side of a *facet*
``(k, l)``; it is matched with the run of ``l`` facing it. Facets are the edges, and the
places where three (or, in a square lattice, four) particles meet are the vertices, of the
polygonal facet network.

Facet geometry. Walking ccw around ``k`` the run goes ``r_0 .. r_m``; ``l``'s facing run goes
the other way round, ``s_0 .. s_n`` with ``s_n`` opposite ``r_0``. With ``l``'s nodes brought
next to ``k``'s by one lattice shift ``S`` (per facet),

    A = (x[r_0] + x[s_n] + S) / 2,   B = (x[r_m] + x[s_0] + S) / 2,
    L = |B - A|,   t = (B - A) / L,   theta = atan2(t_y, t_x) mod pi,   n = (t_y, -t_x).

An end is a *junction* if, on both sides, a third particle (partner not in ``{-1, k, l}``)
appears among the ``junction_gap + 1`` ring nodes beyond the run's end, i.e. after at most
``junction_gap`` non-contact nodes. Ends that open on a void on either side are not junctions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats
from scipy.optimize import linear_sum_assignment

from hydrogel_dolfinx.periodic import minimum_image, validate_box, wrap

__all__ = [
    "Facet",
    "contact_partner",
    "contact_triangles",
    "facet_counts",
    "facet_kinematics",
    "facet_network",
    "fit_amplitude",
]


@dataclass(frozen=True, eq=False)
class Facet:
    """One facet between particles ``k < l`` (``particles``).

    ``nodes = (nodes_k, nodes_l)``: each side's nodes in ccw order of its own particle, so
    ``nodes_k[0]`` faces ``nodes_l[-1]`` (end ``a``) and ``nodes_k[-1]`` faces ``nodes_l[0]``
    (end ``b``). ``shift`` (2,) int: lattice shift such that ``x[nodes_l] + shift * box`` lies next
    to ``x[nodes_k]``; ``a``, ``b``, ``t`` are in ``k``'s frame. ``junction[e]`` tells whether end
    ``e`` (0: a, 1: b) is a vertex of the network, ``others[e]`` the third particles seen there
    (one at a triple junction, two at a four-particle vertex).
    """

    particles: tuple[int, int]
    nodes: tuple[NDArray[np.int64], NDArray[np.int64]]
    shift: NDArray[np.int64]
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    t: NDArray[np.float64]
    theta: float
    length: float
    junction: tuple[bool, bool]
    others: tuple[tuple[int, ...], tuple[int, ...]]


@dataclass(frozen=True, eq=False)
class _Run:
    nodes: NDArray[np.int64]
    before: frozenset[int]  # third particles seen beyond the first node
    after: frozenset[int]  # ... and beyond the last node


def _nearest_other(
    x: NDArray[np.float64], owner: NDArray, pairs: ArrayLike, box: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Per node the nearest node of another particle among ``pairs`` (-1 if none) and its
    minimum-image distance (inf if none)."""
    n = x.shape[0]
    near = np.full(n, -1, dtype=np.int64)
    dist = np.full(n, np.inf)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if pairs.shape[0] == 0:
        return near, dist
    node = np.concatenate([pairs[:, 0], pairs[:, 1]])
    other = np.concatenate([pairs[:, 1], pairs[:, 0]])
    keep = owner[node] != owner[other]
    node, other = node[keep], other[keep]
    d = minimum_image(x[node] - x[other], box)
    r = np.sqrt(np.einsum("ij,ij->i", d, d))
    # sort by node, then distance: the first entry of each node is its nearest partner
    order = np.lexsort((r, node))
    first = np.ones(order.size, dtype=bool)
    first[1:] = node[order[1:]] != node[order[:-1]]
    pick = order[first]
    near[node[pick]] = other[pick]
    dist[node[pick]] = r[pick]
    return near, dist


def contact_partner(
    x: ArrayLike, owner: ArrayLike, pairs: ArrayLike, box: ArrayLike, rc: float
) -> NDArray[np.int64]:
    """Per node ``i``: ``owner[j*]`` for its nearest node ``j*`` of another particle (searched
    among ``pairs``, e.g. a neighbour list of range ``>= rc``) if ``|mi(x_i - x_j*)| < rc``, else
    -1."""
    x = np.asarray(x, dtype=np.float64)
    owner = np.asarray(owner).reshape(-1)
    near, dist = _nearest_other(x, owner, pairs, validate_box(box))
    return np.where(dist < rc, owner[np.maximum(near, 0)], -1).astype(np.int64)


def _ring_runs(p: NDArray[np.int64]) -> list[tuple[int, int]]:
    """Maximal cyclic runs of equal values of ``p`` as ``(start, stop)`` ring positions, ``stop``
    exclusive and possibly ``> len(p)`` (positions are taken mod ``len(p)``). A constant ring has
    no ends and gives no runs."""
    starts = np.flatnonzero(p != np.roll(p, 1))
    if starts.size == 0:
        return []
    stops = np.append(starts[1:], starts[0] + p.size)
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def _side_runs(
    partner: NDArray[np.int64], rings: list[NDArray[np.int64]], min_nodes: int, junction_gap: int
) -> dict[tuple[int, int], list[_Run]]:
    """All runs of ``min_nodes`` or more nodes, keyed by (particle, partner)."""
    runs: dict[tuple[int, int], list[_Run]] = {}
    scan = np.arange(junction_gap + 1)
    for k, ring in enumerate(rings):
        ring = np.asarray(ring, dtype=np.int64)
        p = partner[ring]
        m = ring.size
        for start, stop in _ring_runs(p):
            q = int(p[start % m])  # the particle facing this run
            if q < 0 or stop - start < min_nodes:
                continue
            # junction test on the raw partners, so a short (dropped) run of a third particle
            # still marks the end as a vertex
            before = p[(start - 1 - scan) % m]
            after = p[(stop + scan) % m]
            runs.setdefault((k, q), []).append(
                _Run(
                    nodes=ring[np.arange(start, stop) % m],
                    before=frozenset(int(v) for v in before if v >= 0 and v != q),
                    after=frozenset(int(v) for v in after if v >= 0 and v != q),
                )
            )
    return runs


def facet_network(
    x: ArrayLike,
    owner: ArrayLike,
    rings: list[NDArray[np.int64]],
    partner: ArrayLike,
    box: ArrayLike,
    rc: float,
    min_nodes: int = 2,
    junction_gap: int = 3,
) -> list[Facet]:
    """Facets of the packing (see module docstring), ordered by ``(k, l)``, from the contact
    partner of every node (``partner (N,)``, e.g. :func:`contact_partner`; a contact model
    may use its own rule, such as the barrier's nearest edge within dhat).

    Runs shorter than ``min_nodes`` are ignored (isolated near-contacts at corners). Runs of
    ``k`` facing ``l`` and of ``l`` facing ``k`` are paired by minimum-image distance of their
    node means (optimal assignment, so a pair touching along two facets through the periodic
    boundary gives two facets); a pairing farther apart than ``rc`` plus half the longer run's
    chord, and runs left without a partner run, give no facet.
    """
    x = np.asarray(x, dtype=np.float64)
    box = validate_box(box)
    partner = np.asarray(partner, dtype=np.int64).reshape(-1)
    if partner.shape != (x.shape[0],):
        raise ValueError(f"partner: one entry per node ({x.shape[0]}), got {partner.shape}")
    runs = _side_runs(partner, rings, int(min_nodes), int(junction_gap))
    facets: list[Facet] = []
    for k, j in sorted(key for key in runs if key[0] < key[1]):  # j: the docstring's l
        side_k, side_l = runs[(k, j)], runs.get((j, k), [])
        if not side_l:
            continue
        mk = np.array([x[r.nodes].mean(axis=0) for r in side_k])
        ml = np.array([x[r.nodes].mean(axis=0) for r in side_l])
        d = ml[None, :, :] - mk[:, None, :]
        dist = np.linalg.norm(minimum_image(d, box), axis=-1)
        rows, cols = linear_sum_assignment(dist)
        for ir, jr in zip(rows, cols, strict=True):
            rk, rl = side_k[ir], side_l[jr]
            chord = max(
                np.linalg.norm(x[rk.nodes[-1]] - x[rk.nodes[0]]),
                np.linalg.norm(x[rl.nodes[-1]] - x[rl.nodes[0]]),
            )
            if dist[ir, jr] > rc + 0.5 * chord:
                continue
            shift = np.rint((minimum_image(d[ir, jr], box) - d[ir, jr]) / box).astype(np.int64)
            offset = shift * box
            a = 0.5 * (x[rk.nodes[0]] + x[rl.nodes[-1]] + offset)
            b = 0.5 * (x[rk.nodes[-1]] + x[rl.nodes[0]] + offset)
            length = float(np.linalg.norm(b - a))
            if length == 0.0:  # both sides collapse to a point: no direction to report
                continue
            t = (b - a) / length
            theta = float(np.mod(np.arctan2(t[1], t[0]), np.pi))
            if theta >= np.pi:  # mod of a tiny negative angle rounds up to pi
                theta -= np.pi
            facets.append(
                Facet(
                    particles=(k, j),
                    nodes=(rk.nodes, rl.nodes),
                    shift=shift,
                    a=a,
                    b=b,
                    t=t,
                    theta=theta,
                    length=length,
                    junction=(bool(rk.before and rl.after), bool(rk.after and rl.before)),
                    others=(
                        tuple(sorted(rk.before | rl.after)),
                        tuple(sorted(rk.after | rl.before)),
                    ),
                )
            )
    return facets


def facet_counts(facets: list[Facet], n_particles: int) -> NDArray[np.int64]:
    """Number of distinct facets each particle belongs to, shape ``(n_particles,)``."""
    if not facets:
        return np.zeros(n_particles, dtype=np.int64)
    return np.bincount(
        np.array([f.particles for f in facets]).ravel(), minlength=n_particles
    ).astype(np.int64)


def contact_triangles(
    facets: list[Facet], x: ArrayLike, centroids: ArrayLike, box: ArrayLike
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Triangles of three mutually touching particles: ``(T, 3)`` particle indices and
    ``(T, 3, 2)`` image shifts relative to ``wrap(centroids)``, the format of
    :func:`~hydrogel_dolfinx.analysis.centroids.periodic_delaunay`, so that
    :func:`~hydrogel_dolfinx.analysis.centroids.delaunay_strain` takes them as they are.

    Each facet ``(k, l)`` joins the images of ``c_k`` and ``c_l`` nearest its two sides (so
    ``centroids`` may be in any image); a triangle is a closed loop of three such joins (a pair
    touching through two images gives two joins). A four-particle vertex gives no triangle,
    so these need not tile the cell.
    """
    x = np.asarray(x, dtype=np.float64)
    c = np.asarray(centroids, dtype=np.float64).reshape(-1, 2)
    box = validate_box(box)
    adj: dict[int, set[tuple[int, tuple[int, int]]]] = {}
    for fac in facets:
        k, j = fac.particles
        mk = x[fac.nodes[0]].mean(axis=0)
        ml = x[fac.nodes[1]].mean(axis=0) + fac.shift * box
        # c_l's image next to side l, seen from c_k's image next to side k
        rel = (ml + minimum_image(c[j] - ml, box)) - (mk + minimum_image(c[k] - mk, box))
        s = tuple(int(v) for v in np.rint((rel - (c[j] - c[k])) / box))
        adj.setdefault(k, set()).add((j, s))
        adj.setdefault(j, set()).add((k, (-s[0], -s[1])))
    seen, tris, shifts = set(), [], []
    for k, joins in adj.items():
        for (j, s1) in joins:
            for (m, s2) in joins:
                if m == j and s1 == s2:
                    continue
                if (m, (s2[0] - s1[0], s2[1] - s1[1])) not in adj.get(j, ()):
                    continue
                verts = [(k, (0, 0)), (j, s1), (m, s2)]
                first = min(verts)
                key = tuple(sorted((v, (a - first[1][0], b - first[1][1]))
                                   for v, (a, b) in verts))
                if key in seen:
                    continue
                seen.add(key)
                tris.append([v for v, _ in key])
                shifts.append([sh for _, sh in key])
    tri = np.array(tris, dtype=np.int64).reshape(-1, 3)
    stored = np.array(shifts, dtype=np.int64).reshape(-1, 3, 2)
    wrapped = np.rint((wrap(c, box) - c) / box).astype(np.int64)
    return tri, stored - wrapped[tri]


def facet_kinematics(
    facets: list[Facet],
    x: ArrayLike,
    du: ArrayLike,
    centroids: ArrayLike,
    d_centroids: ArrayLike | None,
    box: ArrayLike,
    dbox: ArrayLike | None = None,
) -> dict[str, NDArray]:
    r"""Slip and stretch of every facet for a node increment ``du (N, 2)``.

    With ``<du>_k``, ``<du>_l`` the mean increments of the two sides, ``c_k``, ``c_l`` the
    particle centroids and ``n = (t_y, -t_x)``:

        omega = t . (<du>_l - <du>_k) / (n . (c_l - c_k)),
        eps_L = t . (du_B - du_A) / L,   du_A, du_B = mean increment of the two end nodes.

    ``omega`` equals ``[t.<du>_+ - t.<du>_-] / (n.(c_+ - c_-))`` with ``+`` the particle on the
    ``+n`` side: the expression is unchanged by swapping ``k, l`` and by ``t -> -t``. If every
    particle translates with the affine motion of its centroid under ``x -> x + E x``,
    ``E = eps diag(1, -1)``, then ``omega = t.E.n = eps sin(2 theta)`` whenever ``c_l - c_k`` is
    parallel to ``n`` (otherwise ``+ eps cos(2 theta) tan(delta)``, ``delta`` the misalignment).
    An affine ``du = E x`` gives ``eps_L = t.E.t = eps cos(2 theta)`` exactly.

    Periodic images: a copy of a node shifted by ``S = s * box`` moves by ``du + s * dbox``, with
    ``dbox`` the increment of the cell (``None``: fixed cell; a pure shear step of a deforming
    cell has ``dbox = eps * (Lx, -Ly)``). The centroid image used for each facet is the one
    nearest that side's facet nodes, which stays right for a pair touching along two facets.
    ``d_centroids`` (may be None) gives the centroid-based slip
    ``omega_centroid = t . (dc_l - dc_k) / (n . (c_l - c_k))`` for comparison.

    The parts of ``omega``, for other readings of the slip: ``jump`` = t·(<du>_l − <du>_k)
    (the raw tangential jump), ``separation`` = n·(c_l − c_k), ``distance`` = |c_l − c_k|,
    and ``gap_jump`` = t·E·(m_l − m_k), the jump an affine ``du = E x`` makes between the two
    side means ``m`` (the shear of the contact skin, not slip), with ``E = diag(dbox / box)``.

    Returns arrays over facets: ``theta``, ``length``, ``t (F, 2)``, ``omega``, ``eps_L``,
    ``jump``, ``separation``, ``distance``, ``gap_jump``, ``particles (F, 2)``,
    ``junction (F, 2)`` and, with ``d_centroids``, ``omega_centroid``.
    """
    x = np.asarray(x, dtype=np.float64)
    du = np.asarray(du, dtype=np.float64)
    c = np.asarray(centroids, dtype=np.float64)
    box = validate_box(box)
    dbox = np.zeros(2) if dbox is None else np.asarray(dbox, dtype=np.float64)
    dc = None if d_centroids is None else np.asarray(d_centroids, dtype=np.float64)
    nf = len(facets)
    omega, omega_c, eps_l = np.empty(nf), np.empty(nf), np.empty(nf)
    jump, sep_n, dist, gap = np.empty(nf), np.empty(nf), np.empty(nf), np.empty(nf)
    strain = dbox / box  # diagonal of E
    for f, fac in enumerate(facets):
        (k, j), (nk, nl) = fac.particles, fac.nodes  # j: the docstring's l
        t = fac.t
        n = np.array([t[1], -t[0]])
        off, doff = fac.shift * box, fac.shift * dbox
        du_k, du_l = du[nk], du[nl] + doff
        # centroid images next to each side's facet nodes (in k's frame)
        mk, ml = x[nk].mean(axis=0), x[nl].mean(axis=0) + off
        ck = mk + minimum_image(c[k] - mk, box)
        cl = ml + minimum_image(c[j] + off - ml, box)
        sep = float(n @ (cl - ck))
        jump[f] = t @ (du_l.mean(axis=0) - du_k.mean(axis=0))
        omega[f] = jump[f] / sep
        sep_n[f], dist[f] = sep, float(np.linalg.norm(cl - ck))
        gap[f] = t @ (strain * (ml - mk))
        if dc is not None:
            sk = np.rint((ck - c[k]) / box)
            sl = np.rint((cl - c[j]) / box)
            omega_c[f] = t @ ((dc[j] + sl * dbox) - (dc[k] + sk * dbox)) / sep
        du_a = 0.5 * (du_k[0] + du_l[-1])
        du_b = 0.5 * (du_k[-1] + du_l[0])
        eps_l[f] = t @ (du_b - du_a) / fac.length
    out: dict[str, NDArray] = {
        "theta": np.array([fac.theta for fac in facets], dtype=np.float64),
        "length": np.array([fac.length for fac in facets], dtype=np.float64),
        "t": np.array([fac.t for fac in facets], dtype=np.float64).reshape(nf, 2),
        "omega": omega,
        "eps_L": eps_l,
        "jump": jump,
        "separation": sep_n,
        "distance": dist,
        "gap_jump": gap,
        "particles": np.array([fac.particles for fac in facets], dtype=np.int64).reshape(nf, 2),
        "junction": np.array([fac.junction for fac in facets], dtype=bool).reshape(nf, 2),
    }
    if dc is not None:
        out["omega_centroid"] = omega_c
    return out


def fit_amplitude(
    theta: ArrayLike,
    y: ArrayLike,
    basis: str | Callable[[NDArray[np.float64]], NDArray[np.float64]] = "sin",
    confidence: float = 0.95,
    weights: ArrayLike | None = None,
) -> tuple[float, float, int]:
    r"""Least-squares amplitude of ``y = A f(2 theta)``, ``f`` = sin, cos or a callable.

    ``A = sum w f y / sum w f^2`` (``w = 1`` unless ``weights``, e.g. facet lengths, are
    given); with residual variance ``s^2 = sum w (y - A f)^2 / (n - 1)`` the standard error is
    ``s / sqrt(sum w f^2)`` and the half-width of the ``confidence`` interval is that times the
    Student-t quantile with ``n - 1`` degrees of freedom. Non-finite entries are skipped.
    Returns ``(A, half_width, n)``.
    """
    funcs = {"sin": np.sin, "cos": np.cos}
    f_of = funcs[basis] if isinstance(basis, str) else basis
    f = np.asarray(f_of(2.0 * np.asarray(theta, dtype=np.float64)), dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    w = np.ones_like(y) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    ok = np.isfinite(f) & np.isfinite(y) & np.isfinite(w)
    f, y, w = f[ok], y[ok], w[ok]
    n = int(f.size)
    ff = float(w @ (f * f))
    if n == 0 or ff == 0.0:
        return float("nan"), float("nan"), n
    amp = float(w @ (f * y)) / ff
    if n < 2:
        return amp, float("inf"), n
    r = y - amp * f
    se = np.sqrt(float(w @ (r * r)) / (n - 1) / ff)
    half = float(stats.t.ppf(0.5 + 0.5 * confidence, n - 1) * se)
    return amp, half, n
