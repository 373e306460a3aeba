"""The partition-of-unity barrier (contact.smooth_barrier): no double count, frictionless flat
surfaces, derivatives, periodic images, self-contact of a real fold, admissibility."""

import math

import numpy as np
import pytest
from test_barrier import KAPPA, _taylor, lattice_packing, polygon, rings_of, two_circles

from hydrogel_dolfinx.contact import smooth_barrier
from hydrogel_dolfinx.contact.barrier import BarrierLaw, barrier, point_edge_distance
from hydrogel_dolfinx.contact.smooth_barrier import (
    RAMP,
    SmoothPeriodicBarrier,
    first_root,
    line_partition_terms,
    project_psd,
    ramp,
)

DHAT = 0.1


def test_ramp_is_a_c2_partition_of_unity():
    x = np.linspace(-1.5, 1.5, 301)
    psi, d1, d2 = ramp(x)
    np.testing.assert_allclose(psi + ramp(-x)[0], 1.0, atol=1e-15)
    assert psi[0] == 0.0 and psi[-1] == 1.0 and np.all(np.diff(psi) >= 0)
    for edge in (-1.0, 1.0):  # value, slope and curvature continuous at the ends
        assert ramp(np.array([edge]))[1][0] == pytest.approx(0.0, abs=1e-15)
        assert ramp(np.array([edge]))[2][0] == pytest.approx(0.0, abs=1e-15)
    h = 1e-6  # the derivatives are those of psi in x; central differences are O(h^2) except
    # at x = ±1, where psi''' jumps (by 15) and the difference of psi' is O(h) off
    np.testing.assert_allclose(d1, (ramp(x + h)[0] - ramp(x - h)[0]) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(d2, (ramp(x + h)[1] - ramp(x - h)[1]) / (2 * h), atol=20 * h)


def flat_chain(n, spacing, jitter, seed):
    """Edges of a straight surface along y = 0 (outside: y > 0), jittered node spacing, and the
    ramp half-width of each node as the kernel sets it."""
    rng = np.random.default_rng(seed)
    s = np.arange(n) * spacing
    s[1:-1] += rng.uniform(-jitter, jitter, n - 2) * spacing
    nodes = np.c_[s[::-1], np.zeros(n)]  # right to left: counter-clockwise for a body below
    length = np.abs(np.diff(s))
    shortest = np.minimum(np.r_[np.inf, length[::-1]], np.r_[length[::-1], np.inf])
    return nodes, np.minimum(RAMP * DHAT, 0.25 * shortest)


@pytest.mark.parametrize("gap", [0.01, 0.04, 0.09])
def test_a_vertex_sliding_over_a_flat_surface_feels_no_friction(gap):
    nodes, delta = flat_chain(40, 0.1, 0.3, 2)
    a, b = nodes[:-1], nodes[1:]
    sign = np.ones(len(a))
    slides = np.linspace(1.0, 2.0, 401)  # over ~10 jittered nodes
    energy, force = [], []
    for t in slides:
        v = np.broadcast_to([t, gap], a.shape)
        _, omega, f, g = line_partition_terms(v, a, b, sign, delta[:-1], delta[1:], DHAT, 1)
        energy.append(f.sum())
        force.append(g.reshape(-1, 3, 2).sum(1))  # each pair's three forces balance
        gv = g[:, :2].sum(0)
        assert omega[omega > 0].size in (1, 2) and abs(gv[0]) < 1e-12 * abs(gv[1])
    # exactly one edge's worth everywhere: b(gap), whatever the spacing and the registry
    np.testing.assert_allclose(energy, barrier(gap, DHAT)[0], rtol=1e-13)
    np.testing.assert_allclose(np.concatenate(force), 0.0, atol=1e-12 * abs(barrier(gap, DHAT)[1]))
    # the plain pair sum counts the node under the vertex twice
    plain = [barrier(point_edge_distance(np.broadcast_to([t, gap], a.shape), a, b), DHAT)[0]
             .sum() for t in slides]
    assert max(plain) > 1.3 * min(plain)


def test_terms_of_a_pair_do_not_depend_on_the_others():
    """The derivatives are evaluated for the active pairs only: each pair's terms must be
    those it has alone, bit for bit, and an inactive pair's exactly zero."""
    nodes, delta = flat_chain(12, 0.1, 0.3, 3)
    a, b = nodes[:-1], nodes[1:]
    rng = np.random.default_rng(5)
    v = np.c_[rng.uniform(0.0, 1.1, a.shape[0]), rng.uniform(-0.02, 1.5 * DHAT, a.shape[0])]
    sign = np.ones(len(a))
    terms = line_partition_terms(v, a, b, sign, delta[:-1], delta[1:], DHAT, 2)
    d, omega = terms[:2]
    active = (omega > 0) & (d > 0) & (d < DHAT)
    assert 0 < active.sum() < active.size  # both kinds are tested
    for p in range(a.shape[0]):
        alone = line_partition_terms(v[p:p + 1], a[p:p + 1], b[p:p + 1], sign[p:p + 1],
                                     delta[p:p + 1], delta[p + 1:p + 2], DHAT, 2)
        for full, single in zip(terms, alone, strict=True):
            assert np.array_equal(full[p], single[0])
    assert not np.any(terms[3][~active]) and not np.any(terms[4][~active])


def test_blocks_in_vertex_dofs_are_einsums_bit_for_bit():
    """Mᵀ H M by its signed terms in einsum's order: the same bits, so that runs before and
    after the shortcut repeat each other; in the other order the sums differ."""
    rng = np.random.default_rng(2)
    H = rng.normal(size=(4000, 4, 4)) * 10.0 ** rng.uniform(-8, 8, (4000, 4, 4))
    M = smooth_barrier._M
    blocks = smooth_barrier._to_dofs(H)
    assert np.array_equal(blocks, np.einsum("ki,pkl,lj->pij", M, H, M))
    other = np.zeros_like(blocks)  # the same terms, l outer and k inner
    for i in range(6):
        for j in range(6):
            for m in range(4):
                for k in range(4):
                    other[:, i, j] += M[k, i] * M[m, j] * H[:, k, m]
    assert np.allclose(other, blocks, rtol=1e-12, atol=0) and not np.array_equal(other, blocks)


def test_free_circle_has_zero_energy():
    n = 48
    rng = np.random.default_rng(5)
    t = 2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
    rest = np.c_[np.cos(t), np.sin(t)]
    rings, owner = rings_of([n])
    for dhat in (0.05, 0.2, 0.5, 0.9):
        pb = SmoothPeriodicBarrier(rest, rings, owner, BarrierLaw(dhat, KAPPA), skin=0.05)
        pb.update(2.0 * rest + 5.0, [12.0, 11.0])
        assert pb.energy() == 0.0 and len(pb.active_pairs()) == 0
        assert not pb.gradient().any() and pb.inadmissible() is None


def c_ring(gap, n_arc=60, n_cap=6):
    """A C-shaped particle (annulus sector, radii 1 and 1.3) whose two end caps face each other
    across empty space ``gap`` wide at the inner radius: a surface folded onto itself from the
    outside, the caps far apart along the ring."""
    half = math.asin(0.5 * gap)  # inner corners at chord distance gap
    t = np.linspace(half, 2 * math.pi - half, n_arc)
    outer = 1.3 * np.c_[np.cos(t), np.sin(t)]
    inner = 1.0 * np.c_[np.cos(t[::-1]), np.sin(t[::-1])]
    cap = np.linspace(1.0, 1.3, n_cap + 2)[1:-1]
    cap_end = np.c_[cap[::-1] * math.cos(t[-1]), cap[::-1] * math.sin(t[-1])]
    cap_start = np.c_[cap * math.cos(t[0]), cap * math.sin(t[0])]
    x = np.vstack([cap_start, outer, cap_end, inner]) + 3.0  # counter-clockwise
    rings, owner = rings_of([len(x)])
    return x, rings, owner, np.array([7.0, 6.5])


def test_a_real_fold_has_self_contact_energy_and_exact_derivatives():
    x, rings, owner, box = c_ring(0.5 * DHAT)
    pb = SmoothPeriodicBarrier(x, rings, owner, BarrierLaw(DHAT, KAPPA), skin=0.02)
    pb.update(x, box)
    assert pb.self_contacts() > 0 and pb.energy() > 0 and pb.inadmissible() is None
    # only the two caps touch: every active pair joins one cap's vertex to the other's edge
    assert pb.min_distance() == pytest.approx(0.5 * DHAT, rel=0.05)
    rE, rg = _taylor(pb, x, box, np.random.default_rng(3))
    assert np.all(rE > 1.9) and np.all(rg > 1.9), (rE, rg)
    H = pb.hessian()
    assert abs(H - H.T).max() < 1e-9 * abs(H).max()


def test_the_projected_hessian_is_the_nearest_semi_definite_one_pair_by_pair():
    rng = np.random.default_rng(5)
    a = rng.standard_normal((40, 6, 6))
    blocks = a + a.transpose(0, 2, 1)
    p = project_psd(blocks)
    assert np.allclose(p, p.transpose(0, 2, 1), atol=1e-12)
    assert np.linalg.eigvalsh(p).min() > -1e-12
    # the part removed is the negative spectrum: P − B is semi-definite, and P = B for B ≥ 0
    assert np.linalg.eigvalsh(p - blocks).min() > -1e-12
    assert np.allclose(project_psd(p), p, atol=1e-12)
    # on a fold the projection removes negative curvature and keeps the pairs' couplings
    x, rings, owner, box = c_ring(0.5 * DHAT)
    pb = SmoothPeriodicBarrier(x, rings, owner, BarrierLaw(DHAT, KAPPA), skin=0.02)
    pb.update(x, box)
    exact, projected = pb.hessian().toarray(), pb.hessian(project=True).toarray()
    scale = abs(exact).max()
    assert np.linalg.eigvalsh(exact).min() < -1e-6 * scale
    assert np.linalg.eigvalsh(projected).min() > -1e-12 * scale  # a sum of PSD blocks
    assert set(zip(*np.nonzero(projected), strict=True)) <= set(zip(*np.nonzero(exact),
                                                                     strict=True))


def test_taylor_across_the_periodic_boundary_and_couplings():
    x, rest, rings, owner, box, _ = lattice_packing(2)
    pb = SmoothPeriodicBarrier(rest, rings, owner, BarrierLaw(DHAT, KAPPA), skin=0.02)
    rE, rg = _taylor(pb, x, box, np.random.default_rng(11))
    assert pb.rebuilds == 1 and np.all(rE > 1.9) and np.all(rg > 1.9), (rE, rg)
    Hc = pb.hessian().tocoo()
    i, j = Hc.row // 2, Hc.col // 2
    off = (i != j) & (Hc.data != 0)
    got = {(int(a), int(b)) for a, b in zip(np.minimum(i, j)[off], np.maximum(i, j)[off],
                                              strict=True)}
    assert got and got <= {tuple(q) for q in pb.coupling_pairs().tolist()}


def test_stale_candidates_within_half_skin_are_exact():
    x, rest, rings, owner, box, _ = lattice_packing(4)
    skin = 0.04
    pb = SmoothPeriodicBarrier(rest, rings, owner, BarrierLaw(DHAT, KAPPA), skin=skin)
    pb.update(x, box)
    rng = np.random.default_rng(9)
    for _ in range(3):
        u = rng.normal(size=x.shape)
        y = x + 0.49 * skin * u / np.linalg.norm(u, axis=1, keepdims=True)
        pb.update(y, box)
        fresh = SmoothPeriodicBarrier(rest, rings, owner, BarrierLaw(DHAT, KAPPA), skin=skin)
        fresh.update(y, box)
        assert pb.energy() == pytest.approx(fresh.energy(), rel=1e-12)
        np.testing.assert_allclose(pb.gradient(), fresh.gradient(), rtol=1e-10, atol=1e-14)
    assert pb.rebuilds == 1


def corner_and_circle(depth, lateral, n=200):
    """A square (side 2) and, to its right, a 200-gon of radius 1 whose leftmost vertex sits
    ``lateral`` beyond the square's top-right corner and ``depth`` below the top side's line:
    outside the square, in the wedge between that line and the right side while ``lateral`` is
    inside the top side's ramp. (The 200-gon turns by 1.8° a node: no wedge of its own near
    the corner.)"""
    sq = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    p = np.array([2.0 + lateral, 2.0 - depth])
    circle = polygon(p + (1.0, 0.0), 1.0, n, math.pi)  # vertex 0 at p
    rings, owner = rings_of([4, n])
    return np.vstack([sq, circle]), rings, owner


def test_a_vertex_in_the_wedge_behind_a_convex_corner_is_inadmissible():
    rest, rings, owner = corner_and_circle(0.0, 1.0)
    pb = SmoothPeriodicBarrier(rest, rings, owner, BarrierLaw(DHAT, KAPPA), skin=0.02)
    delta = pb.delta[2]  # ramp half-width at the corner
    assert delta == pytest.approx(RAMP * DHAT)
    # inside the top side's ramp, a little below its line: outside the square, not allowed
    x, _, _ = corner_and_circle(0.2 * delta, 0.5 * delta)
    pb.update(x, [20.0, 20.0])
    assert not pb.intersecting()
    assert "wedge" in pb.inadmissible()
    # beyond the ramp the same depth is an ordinary position beside the square
    x, _, _ = corner_and_circle(0.2 * delta, 1.5 * delta)
    pb.update(x, [20.0, 20.0])
    assert pb.inadmissible() is None and pb.energy() > 0


def test_an_edge_shorter_than_its_ramps_is_inadmissible():
    x, rest, rings, owner, b = two_circles((2.0, 1.5), [7.3, 4.1], gap=0.5)
    pb = SmoothPeriodicBarrier(rest, rings, owner, BarrierLaw(DHAT, KAPPA), skin=0.02)
    y = x.copy()
    y[1] = y[0] + 0.2 * (pb.delta[0] + pb.delta[1]) * (y[1] - y[0]) / np.linalg.norm(y[1] - y[0])
    pb.update(y, b)
    assert "shorter than its two contact ramps" in pb.inadmissible()


def test_first_root_is_the_smallest_positive_root_below_the_bound():
    rng = np.random.default_rng(3)
    c0 = rng.uniform(0.1, 1.0, 200)
    c1, c2 = rng.normal(size=(2, 200))
    c2[:20] = 0.0  # linear rows
    t = first_root(c0, c1, c2, 2.0)
    for k in range(200):
        roots = np.roots([c2[k], c1[k], c0[k]] if c2[k] else [c1[k], c0[k]])
        real = roots[np.isreal(roots)].real
        inside = real[(real > 0) & (real < 2.0)]
        assert t[k] == pytest.approx(inside.min() if inside.size else 2.0, rel=1e-10)


def _corner_step(monkeypatch, wedge, activation, height, drop):
    """The circle of :func:`corner_and_circle` beside the square's top-right corner, its
    leftmost vertex ``height`` above the top side's line and half a ramp to the right, moved
    straight down by ``drop``: the barrier at the start, the positions, the step, and the line
    distances to the top side of the circle's vertices in that side's ramp window."""
    from hydrogel_dolfinx.contact import smooth_barrier

    monkeypatch.setattr(smooth_barrier, "WEDGE_STEP", wedge)
    monkeypatch.setattr(smooth_barrier, "ACTIVATION", activation)
    rest, rings, owner = corner_and_circle(0.0, 1.0)
    pb = SmoothPeriodicBarrier(rest, rings, owner, BarrierLaw(DHAT, KAPPA), skin=0.02)
    delta = pb.delta[2]  # at the corner (2, 2), where the top side (2, 2) -> (0, 2) starts
    x, _, _ = corner_and_circle(-height, 0.5 * delta)
    pb.update(x, [20.0, 20.0])
    assert pb.inadmissible() is None
    dx = np.zeros_like(x)
    dx[4:, 1] = -drop
    window = np.abs(2.0 - x[4:, 0] - 1.0) < 1.0 + delta  # -delta < s < L + delta, L = 2

    def distances(y):
        return y[4:][window, 1] - 2.0

    assert np.count_nonzero(window) >= 3
    return pb, x, dx, distances


@pytest.mark.parametrize("wedge", [False, True])
def test_the_wedge_step_stops_a_vertex_at_the_line_of_a_convex_corner(monkeypatch, wedge):
    pb, x, dx, distances = _corner_step(monkeypatch, wedge, None, 0.3, 0.33)
    alpha = pb.max_step(dx)
    pb.update(x + dx, [20.0, 20.0])
    assert not pb.intersecting() and "wedge" in pb.inadmissible()  # the whole step ends there
    if not wedge:
        assert alpha == 1.0  # the collision-free step sees no polygon in the way
        return
    assert distances(x + alpha * dx).min() == pytest.approx(0.0, abs=1e-12)
    pb.update(x + 0.99 * alpha * dx, [20.0, 20.0])
    assert pb.inadmissible() is None


def test_activation_keeps_a_new_contact_at_its_fraction_of_dhat(monkeypatch):
    pb, x, dx, distances = _corner_step(monkeypatch, True, 0.9, 0.34, 0.1)
    assert distances(x).min() > DHAT  # every pair beyond dhat at the start
    alpha = pb.max_step(dx)
    assert distances(x + alpha * dx).min() == pytest.approx(0.9 * DHAT, rel=1e-9)
