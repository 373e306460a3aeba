"""Sharp point–edge barrier (hydrogel_dolfinx.barrier) against brute force and hand values."""

import math

import ipctk
import numpy as np
import pytest

from hydrogel_dolfinx.contact.barrier import (
    BarrierLaw,
    DistanceBarrier,
    PeriodicBarrier,
    barrier,
    exclusion_width,
    point_edge_distance,
    serial_ipctk,
)
from hydrogel_dolfinx.contact.smooth_barrier import SmoothPeriodicBarrier

KAPPA = 3.0


def polygon(center, radius, n, phase=0.0):
    t = phase + 2.0 * np.pi * np.arange(n) / n
    r = np.broadcast_to(radius, (n,))
    return np.asarray(center, float) + r[:, None] * np.c_[np.cos(t), np.sin(t)]


def rings_of(sizes):
    start = np.concatenate([[0], np.cumsum(sizes)])
    rings = [np.arange(a, b) for a, b in zip(start[:-1], start[1:], strict=True)]
    owner = np.repeat(np.arange(len(sizes)), sizes)
    return rings, owner


def hand_weights(rest, rings):
    """Half the two adjacent rest edge lengths, ring by ring."""
    w = np.zeros(len(rest))
    for r in rings:
        p = rest[r]
        w[r] = 0.5 * (np.linalg.norm(p - np.roll(p, 1, 0), axis=1)
                      + np.linalg.norm(np.roll(p, -1, 0) - p, axis=1))
    return w


def oracle(x, rings, owner, box, dhat, m, images=5):
    """All (vertex, edge, lattice image) with d < dhat from the RAW unwrapped positions, by an
    explicit loop over (2 images + 1)^2 lattice shifts; no wrapping, no minimum image."""
    edges = np.concatenate([np.c_[r, np.roll(r, -1)] for r in rings])
    pos = np.empty(len(x), int)
    size = np.empty(len(x), int)
    for r in rings:
        pos[r], size[r] = np.arange(r.size), r.size
    v, e = (a.ravel() for a in np.meshgrid(np.arange(len(x)), np.arange(len(edges)),
                                            indexing="ij"))
    a, b = edges[e, 0], edges[e, 1]
    same = owner[v] == owner[a]

    def ring_dist(u):
        k = (pos[v] - pos[u]) % size[v]
        return np.minimum(k, size[v] - k)

    near = same & (np.minimum(ring_dist(a), ring_dist(b)) <= m)  # includes edges at v (0)
    found = []
    for t in np.array([(i, j) for i in range(-images, images + 1)
                       for j in range(-images, images + 1)]):
        d = point_edge_distance(x[v], x[a] + t * box, x[b] + t * box)
        keep = (d < dhat) & ~(near & np.all(t == 0))
        found += [(int(p), int(q), float(s), tuple(t)) for p, q, s in zip(v[keep], e[keep],
                                                                          d[keep], strict=True)]
    return found


def lattice_packing(seed, n=16):
    """Six jittered polygons on a triangular lattice sitting on the sides and the corner of a
    non-square cell, gaps 0.015..0.065; each particle unwrapped into a random image."""
    rng = np.random.default_rng(seed)
    a = 1.3
    box = np.array([3 * a, a * math.sqrt(3.0)])
    centres = [(i * a + 0.5 * a * row + 0.02, row * 0.5 * a * math.sqrt(3.0) + 0.01)
               for row in (0, 1) for i in range(3)]
    cells = rng.integers(-2, 3, size=(6, 2))
    parts = [polygon(c, 0.63 * (1 + rng.uniform(-0.02, 0.02, n)), n, rng.uniform(0, 2 * np.pi))
             + k * box for c, k in zip(centres, cells, strict=True)]
    rings, owner = rings_of([n] * 6)
    rest = np.vstack([polygon((0, 0), 0.3, n) for _ in centres])
    return np.vstack(parts), rest, rings, owner, box, cells


def hairpin(seed=3, gap=0.15):
    """A ring flattened into a thin slab (3 x gap, spacing ~0.1) lying across the side x = 0:
    its two long sides are within dhat of each other, far apart along the ring."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 3.0, 31)
    s[1:-1] += rng.uniform(-0.03, 0.03, 29)
    top = np.linspace(0.0, 3.0, 31)  # jittered apart from the bottom: no vertex exactly
    top[1:-1] += rng.uniform(-0.03, 0.03, 29)  # above another (a tie, see the kernel)
    x = np.r_[np.c_[s, np.zeros(31)], np.c_[top[::-1], np.full(31, gap)]] + [-1.2, 2.0]
    rings, owner = rings_of([62])
    return x, polygon((0, 0), 1.0, 62), rings, owner, np.array([7.1, 5.3])


def oracle_energy(found, w, dhat):
    """κ Σ w_v b(d) over the raw pairs ``found``: the plain pair sum."""
    if not found:
        return 0.0
    v = np.array([f[0] for f in found])
    d = np.array([f[2] for f in found])
    return float(np.sum(w[v] * KAPPA * barrier(d, dhat)[0]))


# ---------------------------------------------------------------- ipctk facts the module uses


def _one_pair(d=0.05):
    V = np.array([[0.0, d], [-1.0, 0.0], [1.0, 0.0]])
    return ipctk.CollisionMesh(V, np.array([[1, 2]], np.int32)), V


def test_ipctk_default_barrier_is_on_squared_distance():
    mesh, V = _one_pair()
    col = ipctk.NormalCollisions()
    col.build(mesh, V, 0.1)
    e = ipctk.BarrierPotential(0.1, 1.0)(col, mesh, V)
    assert e == pytest.approx(ipctk.barrier(0.05**2, 0.1**2), rel=1e-12)
    assert e != pytest.approx(barrier(0.05, 0.1)[0], rel=1e-2)
    with serial_ipctk():
        db = DistanceBarrier()
        e = ipctk.BarrierPotential(db, 0.1, 1.0)(col, mesh, V)
    assert e == pytest.approx(-(0.05 - 0.1) ** 2 * math.log(0.5), rel=1e-12)


def test_distance_barrier_derivatives_in_s():
    db, shat = DistanceBarrier(), 0.1**2
    for d in (0.01, 0.05, 0.09):
        s, h = d * d, 1e-7 * d * d
        assert db(s, shat) == pytest.approx(barrier(d, 0.1)[0], rel=1e-12)
        fd1 = (db(s + h, shat) - db(s - h, shat)) / (2 * h)
        fd2 = (db.first_derivative(s + h, shat) - db.first_derivative(s - h, shat)) / (2 * h)
        assert db.first_derivative(s, shat) == pytest.approx(fd1, rel=1e-6)
        assert db.second_derivative(s, shat) == pytest.approx(fd2, rel=1e-6)
    assert db(0.011, shat) == db.first_derivative(0.011, shat) == 0.0
    d = np.array([0.02, 0.07])
    b, b1, b2 = barrier(d, 0.1)
    h = 1e-6
    np.testing.assert_allclose(b1, (barrier(d + h, 0.1)[0] - barrier(d - h, 0.1)[0]) / (2 * h),
                               rtol=1e-6)
    np.testing.assert_allclose(b2, (barrier(d + h, 0.1)[1] - barrier(d - h, 0.1)[1]) / (2 * h),
                               rtol=1e-6)


def test_area_weighting_is_half_vertex_area_and_vv_weights_add():
    """Rings A (convex corner at vertex 1) and B (corner 4 just above it): one vertex–vertex
    collision collecting the four vertex–edge pairs, weight (2 w_1 + 2 w_4) / 2."""
    A = np.array([[0, -0.3], [1, 0.0], [2, -0.3], [1, -2]], float)
    B = np.array([[1.0, 0.05], [1.5, 0.5], [0.5, 0.5]], float)
    rings, _ = rings_of([4, 3])
    V = np.vstack([A, B])
    E = np.concatenate([np.c_[r, np.roll(r, -1)] for r in rings]).astype(np.int32)
    mesh = ipctk.CollisionMesh(V, E)
    w = hand_weights(V, rings)
    np.testing.assert_allclose(mesh.vertex_areas, w, rtol=1e-14)
    col = ipctk.NormalCollisions()
    col.use_area_weighting = True
    col.build(mesh, V, 0.1)
    assert len(col.ev_collisions) == 0 and len(col.vv_collisions) == 1
    assert col.vv_collisions[0].weight == pytest.approx(w[1] + w[4], rel=1e-14)
    B += [0.2, -0.05]  # vertex 4 now faces the interior of edge (1, 2)
    V = np.vstack([A, B])
    col.build(mesh, V, 0.1)
    assert [c.weight for c in col.ev_collisions] == pytest.approx([0.5 * w[4]], rel=1e-14)


# ---------------------------------------------------------------- the energy


def test_one_pair_energy_by_hand():
    """Vertex 4 of a triangle (rest edges 0.3 and 0.5 at it) at d = 0.03 from the interior of
    the top edge of a square; nothing else within dhat: E = w kappa b(d), w = (0.3+0.5)/2."""
    dhat, d = 0.1, 0.03
    sq = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
    tri = np.array([[2.0, 4 + d], [3.0, 5.0], [1.5, 5.5]])
    rest = np.vstack([sq, [[0, 0], [0.3, 0], [0.0, 0.5]]])
    rings, owner = rings_of([4, 3])
    pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(dhat, KAPPA), skin=0.01)
    pb.update(np.vstack([sq, tri]) + 1.0, [20.0, 20.0])
    w = 0.5 * (0.3 + 0.5)
    assert pb.weights[4] == pytest.approx(w)
    assert pb.energy() == pytest.approx(w * KAPPA * -((d - dhat) ** 2) * math.log(d / dhat),
                                        rel=1e-12)
    np.testing.assert_array_equal(pb.active_pairs(), [[4, 2]])
    assert pb.min_distance() == pytest.approx(d, rel=1e-12)
    assert pb.contacts() == {(0, 1)} and pb.self_contacts() == 0
    pb.hessian()
    # one ipctk thread, before and after an evaluation: a worker left in TBB's arena could
    # take a task that calls back into Python and wait for the GIL forever
    assert ipctk.get_num_threads() == 1


def assert_matches_oracle(pb, found, x, rest, rings, box, dhat):
    got = pb.active_pairs()
    # every physical pair exactly once: no duplicates, same multiset as the oracle
    assert len({tuple(p) for p in got.tolist()}) == len(got) == len(found)
    assert sorted(map(tuple, got.tolist())) == sorted((v, e) for v, e, _, _ in found)
    d_or = {(v, e): s for v, e, s, _ in found}
    np.testing.assert_allclose(pb.active_distances(),
                               [d_or[tuple(p)] for p in got.tolist()], rtol=1e-12)
    energy = oracle_energy(found, hand_weights(rest, rings), dhat)
    assert energy > 0 and pb.energy() == pytest.approx(energy, rel=1e-11)


@pytest.mark.parametrize("seed", [0, 1])
def test_periodic_pairs_and_energy_match_oracle(seed):
    x, rest, rings, owner, box, cells = lattice_packing(seed)
    dhat = 0.1
    pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(dhat, KAPPA), skin=0.02)
    pb.update(x, box)
    found = oracle(x, rings, owner, box, dhat, pb.exclusion)
    assert_matches_oracle(pb, found, x, rest, rings, box, dhat)
    # the image of each pair in cell coordinates: interior, across a side, across the corner
    image = {tuple(np.add(t, cells[owner[pb.edges[e, 0]]] - cells[owner[v]]))
             for v, e, _, t in found}
    assert {(0, 0), (0, -1), (-1, 0), (-1, -1)} <= {tuple(-abs(np.array(t))) for t in image}
    assert {(0, 1), (0, 2), (0, 3), (0, 5)} <= pb.contacts()
    assert not pb.intersecting()
    # facet partner: per vertex the owner of the nearest edge of another particle within dhat
    partner = np.full(len(x), -1)
    best = np.full(len(x), np.inf)
    for v, e, d, _ in found:
        if owner[pb.edges[e, 0]] != owner[v] and d < best[v]:
            best[v], partner[v] = d, owner[pb.edges[e, 0]]
    assert np.count_nonzero(partner >= 0) > 20
    np.testing.assert_array_equal(pb.nearest_partner(), partner)


def test_self_pairs_of_a_folded_slab_match_oracle():
    x, rest, rings, owner, box = hairpin()
    dhat = 0.25
    pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(dhat, KAPPA), skin=0.05)
    pb.update(x, box)
    assert pb.exclusion == exclusion_width(dhat, 2 * math.sin(math.pi / 62)) == 4
    found = oracle(x, rings, owner, box, dhat, pb.exclusion, images=1)
    assert len(found) > 40
    assert_matches_oracle(pb, found, x, rest, rings, box, dhat)
    assert pb.self_contacts() == len(found) and pb.contacts() == set()
    assert np.all(pb.nearest_partner() == -1)  # a fold is no facet


def two_circles(offset, box, gap=0.04, n=40):
    """Two circles of radius 1 (dry 0.5) at centre distance 2 + gap, the first at ``offset``."""
    rest = np.vstack([polygon((0, 0), 0.5, n), polygon((0, 0), 0.5, n, 0.3)])
    x = np.vstack([polygon(offset, 1.0, n), polygon(np.add(offset, (2 + gap, 0.0)), 1.0, n, 0.3)])
    rings, owner = rings_of([n, n])
    return x, rest, rings, owner, np.asarray(box, float)


@pytest.mark.parametrize("kernel", [PeriodicBarrier, SmoothPeriodicBarrier])
def test_pair_across_boundary_equals_pair_inside(kernel):
    box = [7.3, 4.1]
    dhat = 0.1
    energies = []
    for offset in [(2.0, 1.5), (5.8, 3.5), (-1.2 + 7.3 * 3, -0.2)]:
        x, rest, rings, owner, b = two_circles(offset, box)
        pb = kernel(rest, rings, owner, BarrierLaw(dhat, KAPPA), skin=0.02)
        pb.update(x, b)
        assert pb.contacts() == {(0, 1)}
        energies.append(pb.energy())
    assert energies[0] > 0
    np.testing.assert_allclose(energies, energies[0], rtol=1e-12)


def test_free_circle_has_zero_energy():
    """A 48-gon with jittered dry spacing, swollen 2x: no spurious self-contact up to
    dhat = 0.9 R_dry (3.8 dry spacings at 0.5), although plain ipctk finds plenty."""
    n = 48
    rng = np.random.default_rng(5)
    t = 2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
    rest = np.c_[np.cos(t), np.sin(t)]
    rings, owner = rings_of([n])
    box = [12.0, 11.0]
    x = 2.0 * rest + [5.0, 5.0]
    for dhat in (0.05, 0.2, 0.5, 0.9):
        pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(dhat, KAPPA), skin=0.05)
        pb.update(x, box)
        assert pb.energy() == 0.0 and len(pb.active_pairs()) == 0
        assert pb.min_distance() == math.inf and pb.hessian().nnz == 0
        assert not pb.gradient().any()
    mesh = ipctk.CollisionMesh(x, np.concatenate([np.c_[r, np.roll(r, -1)] for r in rings])
                               .astype(np.int32))
    col = ipctk.NormalCollisions()
    col.build(mesh, x, 0.5)
    assert len(col) >= n  # the pitfall the ring exclusion removes


def folded_ring(dhat, n=48):
    """Swollen circle (R = 2) with vertex 0 pushed across to dhat/2 from edge (24, 25)."""
    rest = polygon((0, 0), 1.0, n)
    x = polygon((4.0, 4.0), 2.0, n)
    mid = 0.5 * (x[24] + x[25])
    inward = (np.array([4.0, 4.0]) - mid) / np.linalg.norm(np.array([4.0, 4.0]) - mid)
    x[0] = mid + 0.5 * dhat * inward
    rings, owner = rings_of([n])
    return x, rest, rings, owner, np.array([9.0, 8.5])


def test_folded_surface_has_the_self_contact_energy():
    dhat = 0.1
    x, rest, rings, owner, box = folded_ring(dhat)
    pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(dhat, KAPPA), skin=0.02)
    assert 24 > pb.exclusion == exclusion_width(dhat, 2 * math.sin(math.pi / 48))
    pb.update(x, box)
    np.testing.assert_array_equal(pb.active_pairs(), [[0, 24]])
    assert pb.self_contacts() == 1 and pb.contacts() == set()
    assert pb.energy() == pytest.approx(pb.weights[0] * KAPPA * barrier(dhat / 2, dhat)[0],
                                        rel=1e-12)
    assert not pb.intersecting()


# ---------------------------------------------------------------- derivatives


def _taylor(pb, x, box, rng):
    p = rng.uniform(-1, 1, x.shape)
    pb.update(x, box)
    E0, g0, H = pb.energy(), pb.gradient(), pb.hessian()
    Hp = (H @ p.ravel()).reshape(-1, 2)
    rE, rg = [], []
    for h in 1e-4 / 2.0 ** np.arange(4):
        pb.update(x + h * p, box)
        rE.append(abs(pb.energy() - E0 - h * np.sum(g0 * p)))
        rg.append(np.linalg.norm(pb.gradient() - g0 - h * Hp))
    rates = [np.log2(np.array(r[:-1]) / np.array(r[1:])) for r in (rE, rg)]
    assert np.abs(g0).max() > 0
    return rates


@pytest.mark.parametrize("which", ["lattice", "fold"])
def test_taylor_gradient_and_hessian(which):
    rng = np.random.default_rng(11)
    if which == "lattice":
        x, rest, rings, owner, box, _ = lattice_packing(2)
    else:
        x, rest, rings, owner, box = folded_ring(0.1)
    pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(0.1, KAPPA), skin=0.02)
    rE, rg = _taylor(pb, x, box, rng)
    assert pb.rebuilds == 1
    assert np.all(rE > 1.9) and np.all(rg > 1.9), (rE, rg)
    H = pb.hessian()
    assert abs(H - H.T).max() < 1e-9 * abs(H).max()
    # the Hessian couples only pairs announced by coupling_pairs
    Hc = H.tocoo()
    i, j = Hc.row // 2, Hc.col // 2
    off = (i != j) & (Hc.data != 0)
    got = {(int(a), int(b)) for a, b in zip(np.minimum(i, j)[off], np.maximum(i, j)[off],
                                              strict=True)}
    assert got <= {tuple(q) for q in pb.coupling_pairs().tolist()}


# ---------------------------------------------------------------- CCD and intersections


def _ccd(x, dx, rest, rings, owner, box):
    """alpha from max_step; x + dx intersects, x + alpha dx does not."""
    pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(0.1, KAPPA), skin=0.05)
    pb.update(x + dx, box)
    assert pb.intersecting()
    pb.update(x, box)
    alpha = pb.max_step(dx)
    pb.update(x + alpha * dx, box)
    assert not pb.intersecting() and pb.min_distance() > 0
    return alpha


@pytest.mark.parametrize("push", [0.06, 0.5, 1.5])
def test_max_step_stops_before_crossing_across_the_boundary(push):
    x, rest, rings, owner, box = two_circles((5.8, 3.5), [7.3, 4.1], gap=0.04)  # across x = L
    dx = np.zeros_like(x)
    dx[:40, 0] = push  # push the first circle into the second one's image
    alpha = _ccd(x, dx, rest, rings, owner, box)
    # the polygons' gap lies between the circles' 0.04 and 0.04 plus two sagittas (< 0.01)
    assert 0.9 * 0.04 / push < alpha < 0.05 / push


@pytest.mark.parametrize("late", [False, True])
def test_max_step_of_a_step_too_long_for_the_cell(late):
    """A step of 3 (cell height 4.1): the swept ghosts need halving; the hit is in the first
    half, or (late) only at the end after passing below the other circle's image."""
    x, rest, rings, owner, box = two_circles((5.8, 3.5), [7.3, 4.1], gap=0.04)
    dx = np.zeros_like(x)
    if late:
        x[:40, 1] -= 2.5
        dx[:40] = [0.06, 2.5]
    else:
        dx[:40] = [1.0, 3.0]
    alpha = _ccd(x, dx, rest, rings, owner, box)
    assert (0.5 < alpha < 1.0) if late else (0 < alpha < 0.5)


def test_max_step_harmless_step_is_one():
    x, rest, rings, owner, b = two_circles((5.8, 3.5), [7.3, 4.1], gap=0.04)
    pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(0.1, KAPPA), skin=0.05)
    pb.update(x, b)
    dx = np.zeros_like(x)
    dx[:40, 0] = -0.3  # apart
    assert pb.max_step(dx) == 1.0
    assert pb.max_step(np.full_like(x, 2.5)) == 1.0  # rigid translation across the sides
    assert pb.max_step(np.full_like(x, 3.0)) == 1.0  # ... too long for one swept ghost set


def test_intersecting_crossing_polygons():
    x, rest, rings, owner, b = two_circles((5.8, 3.5), [7.3, 4.1], gap=-0.1)
    pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(0.1, KAPPA), skin=0.05)
    pb.update(x, b)
    assert pb.intersecting()
    pb.update(x + np.r_[np.zeros((40, 2)), np.tile([0.2, 0.0], (40, 1))], b)
    assert not pb.intersecting()


# ---------------------------------------------------------------- skin rule


def test_stale_candidates_within_half_skin_are_exact():
    x, rest, rings, owner, box, _ = lattice_packing(4)
    skin = 0.04
    pb = PeriodicBarrier(rest, rings, owner, BarrierLaw(0.1, KAPPA), skin=skin)
    pb.update(x, box)
    pairs = pb.coupling_pairs()
    rng = np.random.default_rng(9)
    for _ in range(3):
        u = rng.normal(size=x.shape)
        y = x + 0.49 * skin * u / np.linalg.norm(u, axis=1, keepdims=True)
        pb.update(y, box)
        fresh = PeriodicBarrier(rest, rings, owner, BarrierLaw(0.1, KAPPA), skin=skin)
        fresh.update(y, box)
        assert pb.energy() == pytest.approx(fresh.energy(), rel=1e-12)
        np.testing.assert_allclose(pb.gradient(), fresh.gradient(), rtol=1e-10, atol=1e-14)
        assert sorted(map(tuple, pb.active_pairs().tolist())) == sorted(
            map(tuple, fresh.active_pairs().tolist()))
    assert pb.rebuilds == 1 and np.array_equal(pb.coupling_pairs(), pairs)
    y = x.copy()
    y[7, 0] += 0.51 * skin
    pb.update(y, box)
    assert pb.rebuilds == 2
    # a change of the cell moves the images (and the shifted originals): a small one keeps the
    # list, exact as before; one that moves some image by more than skin/2 rebuilds it
    small = box * (1 + 0.2 * skin / (3 * box.max()))
    pb.update(y, small)
    fresh = PeriodicBarrier(rest, rings, owner, BarrierLaw(0.1, KAPPA), skin=skin)
    fresh.update(y, small)
    assert pb.rebuilds == 2 and pb.energy() == pytest.approx(fresh.energy(), rel=1e-12)
    pb.update(y, box * 0.98)
    assert pb.rebuilds == 3


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("dhat, stiffness, name", [(0.0, 1.0, "dhat"), (-1, 1.0, "dhat"),
                                                   (np.nan, 1.0, "dhat"), (0.1, 0.0, "stiffness"),
                                                   (0.1, -2.0, "stiffness"), (0.1, "x", "stiff")])
def test_bad_law(dhat, stiffness, name):
    with pytest.raises(ValueError, match=name):
        BarrierLaw(dhat, stiffness)


def test_bad_rings_owner_skin_box():
    law = BarrierLaw(0.1, 1.0)
    rest = polygon((0, 0), 1.0, 6)
    with pytest.raises(ValueError, match="rings"):
        PeriodicBarrier(rest, [np.arange(4), np.arange(4, 6)], np.r_[0, 0, 0, 0, 1, 1], law,
                        skin=0.1)
    with pytest.raises(ValueError, match="rings"):
        PeriodicBarrier(rest, [np.arange(5)], np.zeros(6), law, skin=0.1)
    with pytest.raises(ValueError, match="owner"):
        PeriodicBarrier(rest, [np.arange(3), np.arange(3, 6)], np.zeros(6), law, skin=0.1)
    with pytest.raises(ValueError, match="skin"):
        PeriodicBarrier(rest, [np.arange(6)], np.zeros(6), law, skin=-0.1)
    pb = PeriodicBarrier(rest, [np.arange(6)], np.zeros(6), law, skin=0.1)
    with pytest.raises(RuntimeError, match="update"):
        pb.energy()
    with pytest.raises(ValueError, match="box"):
        pb.update(rest, [2.0, 2.0])  # a particle of diameter 2 needs a larger cell
    with pytest.raises(ValueError, match="x must"):
        pb.update(rest[:5], [5.0, 5.0])
