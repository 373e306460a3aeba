"""Contact law: cut-off continuity, Taylor tests, periodic invariance, Hessian structure."""

import dataclasses

import numpy as np
import pytest

from hydrogel_dolfinx.contact.node_pair import (
    ContactLaw,
    energy,
    gradient,
    hessian_blocks,
    hessian_coo,
    hessian_csr,
    pair_distances,
    pair_potential,
)
from hydrogel_dolfinx.periodic import minimum_image, wrap

BOX = np.array([7.3, 4.1])
LAW = ContactLaw(V0=0.7, R=1.0, a=12.0)  # rc = 1.5


@pytest.fixture(scope="module")
def config():
    """Random walk wrapped into the cell; pairs = all i<j with distance in (0.85R, 1.45R).

    Every pair is inside the cut-off (shifted form active), safely away from rc and from the
    steep core, and consecutive walk points straddle the periodic boundary.
    """
    rng = np.random.default_rng(11)
    n = 40
    steps = rng.uniform(0.9, 1.4, n - 1)
    theta = rng.uniform(0, 2 * np.pi, n - 1)
    hops = steps[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
    walk = np.vstack([[0.3, 0.2], [0.3, 0.2] + np.cumsum(hops, axis=0)])
    x = wrap(walk, BOX)
    i, j = np.triu_indices(n, k=1)
    r = np.linalg.norm(minimum_image(x[i] - x[j], BOX), axis=1)
    keep = (r > 0.85 * LAW.R) & (r < 1.45 * LAW.R)
    pairs = np.column_stack([i[keep], j[keep]]).astype(np.int64)
    raw = np.abs(x[pairs[:, 0]] - x[pairs[:, 1]])
    assert np.any(raw > BOX / 2), "configuration must contain pairs across the boundary"
    assert len(pairs) > 30
    return x, pairs


def _rate(h, rem):
    return np.polyfit(np.log(h), np.log(rem), 1)[0]


# ---------------------------------------------------------------- law and potential


def test_contact_law_defaults_and_frozen():
    law = ContactLaw(V0=2.0, R=0.4)
    assert law.a == 12.0
    assert law.rc == pytest.approx(0.6)
    assert ContactLaw(1.0, 1.0, rc=1.2).rc == 1.2
    with pytest.raises(dataclasses.FrozenInstanceError):
        law.V0 = 3.0  # type: ignore[misc]


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(V0=0.0, R=1.0), "V0"),
        (dict(V0=-1.0, R=1.0), "V0"),
        (dict(V0=1.0, R=-2.0), "R"),
        (dict(V0=1.0, R=np.nan), "R"),
        (dict(V0=1.0, R=1.0, a=-1), "exponent a"),
        (dict(V0=1.0, R=1.0, rc=0.0), "rc"),
        (dict(V0=1.0, R=1.0, rc=np.inf), "rc"),
    ],
)
def test_contact_law_validation_names_parameter(kwargs, word):
    with pytest.raises(ValueError, match=word):
        ContactLaw(**kwargs)


def test_cutoff_continuity():
    law = ContactLaw(V0=1.3, R=0.5, a=8.0, rc=0.9)
    eps = np.logspace(-2, -5, 4)
    phi, dphi, d2phi = pair_potential(law, law.rc - eps)
    v2c = law.a * (law.a + 1) * law.V0 * (law.rc / law.R) ** (-law.a) / law.rc**2
    # Leading Taylor terms at rc: phi ~ V''(rc) eps^2 / 2, phi' ~ -V''(rc) eps, errors O(eps).
    np.testing.assert_array_less(np.abs(phi / (0.5 * v2c * eps**2) - 1), 10 * eps)
    np.testing.assert_array_less(np.abs(dphi / (-v2c * eps) - 1), 10 * eps)
    assert np.all(np.isfinite(d2phi)) and np.all(d2phi > 0)
    np.testing.assert_allclose(d2phi[-1], v2c, rtol=1e-3)
    beyond = np.array([law.rc, law.rc + 1e-12, 1.5 * law.rc, 1e6, np.inf])
    for arr in pair_potential(law, beyond):
        np.testing.assert_array_equal(arr, 0.0)


def test_pair_potential_matches_closed_form_and_derivatives():
    law = LAW
    r = np.linspace(0.7, 1.49, 50)
    phi, dphi, d2phi = pair_potential(law, r)
    v = law.V0 * (r / law.R) ** -law.a
    vc = law.V0 * (law.rc / law.R) ** -law.a
    np.testing.assert_allclose(phi, v - vc + law.a * vc / law.rc * (r - law.rc), rtol=1e-12)
    h = 1e-6
    p_hi, d_hi, _ = pair_potential(law, r + h)
    p_lo, d_lo, _ = pair_potential(law, r - h)
    np.testing.assert_allclose(dphi, (p_hi - p_lo) / (2 * h), rtol=1e-6)
    np.testing.assert_allclose(d2phi, (d_hi - d_lo) / (2 * h), rtol=1e-6)
    assert np.all(phi > 0) and np.all(dphi < 0)  # purely repulsive inside rc
    # r = 0 does not warn or produce nan in a mixed array
    with np.errstate(all="raise"):
        out = pair_potential(law, np.array([2.0, 1.0]))
    assert all(np.all(np.isfinite(o)) for o in out)


# ---------------------------------------------------------------- Taylor tests


def test_taylor_energy_gradient(config):
    x, pairs = config
    rng = np.random.default_rng(5)
    dx = rng.uniform(-1, 1, x.shape)
    e0 = energy(LAW, x, pairs, BOX)
    g0 = gradient(LAW, x, pairs, BOX)
    hs = 1e-2 * 0.5 ** np.arange(6)
    rem = np.array(
        [abs(energy(LAW, x + h * dx, pairs, BOX) - e0 - h * np.sum(g0 * dx)) for h in hs]
    )
    assert _rate(hs, rem) == pytest.approx(2.0, abs=0.1)
    np.testing.assert_allclose(rem[:-1] / rem[1:], 4.0, rtol=0.1)
    # and the first-order term alone converges only linearly (gradient is not zero)
    rem1 = np.array([abs(energy(LAW, x + h * dx, pairs, BOX) - e0) for h in hs])
    assert _rate(hs, rem1) == pytest.approx(1.0, abs=0.1)


def test_taylor_gradient_hessian(config):
    x, pairs = config
    rng = np.random.default_rng(6)
    dx = rng.uniform(-1, 1, x.shape)
    g0 = gradient(LAW, x, pairs, BOX).ravel()
    H = hessian_csr(LAW, x, pairs, BOX)
    hdx = H @ dx.ravel()
    hs = 1e-2 * 0.5 ** np.arange(6)
    rem = np.array(
        [np.linalg.norm(gradient(LAW, x + h * dx, pairs, BOX).ravel() - g0 - h * hdx) for h in hs]
    )
    assert _rate(hs, rem) == pytest.approx(2.0, abs=0.1)
    np.testing.assert_allclose(rem[:-1] / rem[1:], 4.0, rtol=0.1)


# ---------------------------------------------------------------- periodic invariance


def test_boundary_straddling_pair_equals_interior_copy():
    # separation mi(x0 - x1) = (0.6, -0.3): across the x-boundary, then inside the cell
    across = np.array([[0.1, 2.0], [BOX[0] - 0.5, 2.3]])
    inside = np.array([[3.1, 2.0], [2.5, 2.3]])
    pairs = np.array([[0, 1]])
    e_in = energy(LAW, inside, pairs, BOX)
    assert e_in > 0
    # also unwrapped by whole cells, and with the point order swapped
    for xa in (across, across + np.array([2 * BOX[0], -BOX[1]]), across[::-1]):
        assert energy(LAW, xa, pairs, BOX) == pytest.approx(e_in, rel=1e-12)
    np.testing.assert_allclose(
        gradient(LAW, across, pairs, BOX), gradient(LAW, inside, pairs, BOX), rtol=1e-12
    )
    np.testing.assert_allclose(
        hessian_blocks(LAW, across, pairs, BOX), hessian_blocks(LAW, inside, pairs, BOX), rtol=1e-12
    )
    # corner-straddling pair (both components wrapped)
    corner = np.array([[0.2, 0.1], [BOX[0] - 0.4, BOX[1] - 0.5]])
    interior = np.array([[3.2, 2.1], [2.6, 1.5]])
    assert energy(LAW, corner, pairs, BOX) == pytest.approx(energy(LAW, interior, pairs, BOX))
    np.testing.assert_allclose(pair_distances(corner, pairs, BOX), np.hypot(0.6, 0.6))


# ---------------------------------------------------------------- structure


def test_hessian_symmetric_translation_and_third_law(config):
    x, pairs = config
    H = hessian_csr(LAW, x, pairs, BOX)
    assert H.shape == (2 * len(x), 2 * len(x))
    assert abs(H - H.T).max() <= 1e-12 * abs(H).max()
    for t in ([1.0, 0.0], [0.0, 1.0], [0.3, -0.7]):
        tt = np.tile(t, len(x))
        assert np.abs(H @ tt).max() <= 1e-12 * abs(H).max()
    g = gradient(LAW, x, pairs, BOX)
    assert np.abs(g).max() > 0
    np.testing.assert_allclose(g.sum(axis=0), 0.0, atol=1e-12 * np.abs(g).max() * len(x))


def test_hessian_blocks_formula():
    x = np.array([[1.0, 1.0], [2.1, 1.4], [5.0, 3.0]])
    pairs = np.array([[0, 1], [0, 2]])  # second pair beyond rc
    K = hessian_blocks(LAW, x, pairs, BOX)
    d = x[0] - x[1]
    r = np.linalg.norm(d)
    n = d / r
    _, dphi, d2phi = pair_potential(LAW, r)
    expected = d2phi * np.outer(n, n) + dphi / r * (np.eye(2) - np.outer(n, n))
    np.testing.assert_allclose(K[0], expected, rtol=1e-13)
    np.testing.assert_array_equal(K[1], 0.0)


def test_hessian_coo_with_index_permutation(config):
    x, pairs = config
    n = len(x)
    rng = np.random.default_rng(8)
    index = rng.permutation(n)
    rows, cols, vals = hessian_coo(LAW, x, pairs, BOX, index=index)
    assert rows.dtype == np.int64 and cols.dtype == np.int64 and vals.dtype == np.float64
    assert len(rows) == len(cols) == len(vals) == 16 * len(pairs)
    Hp = hessian_csr(LAW, x, pairs, BOX, index=index).toarray()
    H = hessian_csr(LAW, x, pairs, BOX).toarray()
    dof = (2 * index[:, None] + np.arange(2)).ravel()  # new dof of old dof k
    np.testing.assert_allclose(Hp[np.ix_(dof, dof)], H, rtol=0, atol=1e-12 * np.abs(H).max())


def test_empty_pairs():
    x = np.random.default_rng(0).uniform(0, 4, (5, 2))
    for pairs in (np.empty((0, 2), dtype=np.int64), [], np.zeros((0, 2))):
        assert energy(LAW, x, pairs, BOX) == 0.0
        g = gradient(LAW, x, pairs, BOX)
        assert g.shape == (5, 2) and not g.any()
        assert hessian_blocks(LAW, x, pairs, BOX).shape == (0, 2, 2)
        rows, cols, vals = hessian_coo(LAW, x, pairs, BOX)
        assert rows.size == cols.size == vals.size == 0
        assert hessian_csr(LAW, x, pairs, BOX).shape == (10, 10)
        assert pair_distances(x, pairs, BOX).shape == (0,)


@pytest.mark.parametrize("gap_over_R", [0.6, 0.9, 1.2])
def test_wall_energy_per_length_does_not_depend_on_the_element_degree(gap_over_R):
    # two straight facets, surface nodes every s = h/degree; with V0 ∝ s² the pair energy
    # per facet length tends to the same integral for both degrees. The cut-off leaves a
    # jump in V'' at rc, so the sum → integral error is algebraic, O((s/rc)³) (up to 2e-4
    # measured, near the cut-off); a V0 not scaled with s would differ by a factor 4
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.neighbors import allocate

    per_length = []
    for degree in (1, 2):
        config = PackingConfig(n=2, degree=degree)
        law = config.contact_law
        s = config.surface_spacing / degree
        m = int(round(40 * law.rc / s))  # periodic row of many cut-offs, nodes exactly s
        L = m * s  # apart (V0 = s² is the node spacing's: a rounded spacing would bias it)
        row = np.column_stack([np.arange(m) * s, np.zeros(m)])
        x = np.vstack([row, row + [0.5 * s, gap_over_R * law.R]])
        owner = np.repeat([0, 1], m)
        box = np.array([L, 8 * law.rc])
        pairs = allocate(x, owner, box, law.rc, 0.0).pairs
        per_length.append(energy(law, x, pairs, box) / L)
    assert per_length[0] > 0
    coarse = PackingConfig(n=2).surface_spacing / law.rc
    assert per_length[1] == pytest.approx(per_length[0], rel=coarse**3)
