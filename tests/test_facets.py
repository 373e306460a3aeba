"""Facet network, facet kinematics and periodic Delaunay strain on synthetic lattices (no FE).

Particles are rounded regular polygons (square or hexagon: the Minkowski sum of a polygon and a
disk of radius ``RHO``) sampled with node spacing about ``H``, on a lattice of spacing ``D`` such
that facing faces are a gap ``G = 0.7 RC`` apart. The lattice is offset and the centres wrapped,
so particles stick out of the cell and facets cross its boundary.
"""

import dataclasses

import numpy as np
import pytest

from hydrogel_dolfinx import neighbors
from hydrogel_dolfinx.analysis.centroids import delaunay_strain, periodic_delaunay
from hydrogel_dolfinx.analysis.facets import (
    contact_partner,
    contact_triangles,
    facet_counts,
    facet_kinematics,
    facet_network,
    fit_amplitude,
)
from hydrogel_dolfinx.contact.surface import surface_rings
from hydrogel_dolfinx.periodic import minimum_image, wrap

D, RC, H, RHO = 1.0, 0.06, 0.025, 0.08
G = 0.7 * RC
EPS = 1e-3
E = EPS * np.diag([1.0, -1.0])


def rounded_polygon(nsides, apothem, rho, h, phase):
    """Ccw nodes on a rounded regular polygon (faces normal to 0, 2pi/n, ...), arclength from
    the middle of face 0. ``phase = 0`` keeps every mirror symmetry of the polygon (an odd node
    count per side, so no node sits on a corner bisector where two neighbours tie); other
    phases break them."""
    a = apothem - rho  # apothem of the polygon before rounding
    beta = 2 * np.pi / nsides
    s = 2 * a * np.tan(np.pi / nsides)
    sector = s + rho * beta  # half face, corner arc, half face
    per = max(1, round(sector / h))
    m = nsides * (per + 1 - per % 2)
    u = (np.arange(m) + phase) * nsides * sector / m
    j, w = np.divmod(u, sector)
    v = np.array([a, 0.5 * s])  # corner centre in the sector's frame
    psi = np.clip((w - 0.5 * s) / rho, 0.0, beta)
    q = np.clip(w - 0.5 * s - rho * beta, 0.0, None)
    on_arc = v + rho * np.column_stack([np.cos(psi), np.sin(psi)])
    on_next = (v + rho * np.array([np.cos(beta), np.sin(beta)])
               + q[:, None] * np.array([-np.sin(beta), np.cos(beta)]))
    p = np.where((w < 0.5 * s)[:, None], np.column_stack([np.full_like(w, a + rho), w]),
                 np.where((q > 0)[:, None], on_next, on_arc))
    cs, sn = np.cos(j * beta), np.sin(j * beta)
    return np.column_stack([cs * p[:, 0] - sn * p[:, 1], sn * p[:, 0] + cs * p[:, 1]])


def lattice(kind, nx, ny, phase=0.0, rho=RHO, swap=False, offset=(0.3, 0.45)):
    """Nodes, owner, centres and box of an ``nx x ny`` square or hexagonal packing. ``swap``
    exchanges x and y (hexagonal: neighbours along 90/30/150 deg instead of 0/60/120)."""
    i, j = (a.ravel() for a in np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"))
    if kind == "square":
        c = D * np.column_stack([i, j]).astype(float)
        box, nsides = D * np.array([nx, ny], dtype=float), 4
    else:
        c = D * np.column_stack([i + 0.5 * (j % 2), j * np.sqrt(3) / 2])
        box, nsides = D * np.array([nx, ny * np.sqrt(3) / 2]), 6
    c = wrap(c + D * np.asarray(offset), box)
    shape = rounded_polygon(nsides, 0.5 * (D - G), rho, H, phase)
    x = (c[:, None, :] + shape[None]).reshape(-1, 2)
    owner = np.repeat(np.arange(c.shape[0]), shape.shape[0])
    if swap:
        x, c, box = x[:, ::-1].copy(), c[:, ::-1].copy(), box[::-1].copy()
    return x, owner, c, box


def network(x, owner, box, **kw):
    nl = neighbors.allocate(x, owner, box, RC, 0.5 * RC)
    partner = contact_partner(x, owner, nl.pairs, box, RC)
    return facet_network(x, owner, surface_rings(x, owner), partner, box, RC, **kw)


def angle_error(theta, targets_deg):
    """Distance (mod pi) of each angle to the nearest target."""
    diff = np.asarray(theta)[:, None] - np.radians(targets_deg)[None, :]
    return np.abs((diff + np.pi / 2) % np.pi - np.pi / 2).min(axis=1)


def angle_tol(facets, phase):
    """Each end point is the mean of two end nodes, one per side; an end node still has a partner
    within RC across the gap G, so it lies less than RC - G behind its own face plane. Each end
    is then off the mid-line by < (RC - G)/2 and t is tilted by < atan((RC - G)/L). Where those
    nodes fall on the rounded corners is set by the node spacing (phase); with the symmetric
    sampling the two ends mirror each other and the angle is exact."""
    if phase == 0.0:
        return 1e-12
    return float(np.arctan((RC - G) / min(f.length for f in facets)))


# cases: (kind, nx, ny, phase, swap, facet angles in degrees)
SQUARE = [("square", 4, 4, 0.0, False, [0, 90]), ("square", 4, 4, 0.37, False, [0, 90]),
          # 2 x 2 cell: every pair touches along two facets through the periodic boundary
          ("square", 2, 2, 0.37, False, [0, 90])]
HEX = [("hex", 4, 4, 0.0, False, [30, 90, 150]), ("hex", 4, 4, 0.37, True, [0, 60, 120]),
       ("hex", 2, 2, 0.0, True, [0, 60, 120])]


@pytest.mark.parametrize("kind,nx,ny,phase,swap,angles", SQUARE + HEX)
def test_facet_counts_angles_and_junctions(kind, nx, ny, phase, swap, angles):
    # hexagons more rounded: two void nodes at each triple junction (a Plateau border)
    rho = RHO if kind == "square" else 2 * RHO
    x, owner, c, box = lattice(kind, nx, ny, phase, rho=rho, swap=swap)
    n = c.shape[0]
    facets = network(x, owner, box)
    per_particle = 4 if kind == "square" else 6
    assert len(facets) == per_particle * n // 2
    assert np.all(facet_counts(facets, n) == per_particle)
    theta = np.array([f.theta for f in facets])
    assert np.all((theta >= 0) & (theta < np.pi))
    assert np.all(angle_error(theta, angles) <= angle_tol(facets, phase))
    # every end is a vertex of the network. In the square lattice four particles meet there:
    # each side's ring turns to a different neighbour (the diagonal one is beyond RC), so the
    # end is reported as a junction with two third particles; a triple junction has one.
    assert all(f.junction == (True, True) for f in facets)
    n_others = 2 if kind == "square" else 1
    assert all(len(o) == n_others for f in facets for o in f.others)
    # facets crossing the periodic boundary are found and are as long as the others
    assert any(np.any(f.shift != 0) for f in facets)
    lengths = np.array([f.length for f in facets])
    assert np.ptp(lengths) < 2 * (RC - G) + 1e-12


def test_junction_gap_counts_void_nodes():
    x, owner, c, box = lattice("hex", 4, 4, 0.0, rho=2 * RHO)
    nl = neighbors.allocate(x, owner, box, RC, 0.5 * RC)
    rings = surface_rings(x, owner)
    p = contact_partner(x, owner, nl.pairs, box, RC)[rings[0]]
    # two non-contact nodes between consecutive facets of particle 0
    starts = np.flatnonzero(p != np.roll(p, 1))
    assert np.count_nonzero(p < 0) == 2 * 6 and starts.size == 12
    assert all(f.junction == (True, True) for f in network(x, owner, box, junction_gap=2))
    assert all(f.junction == (False, False) for f in network(x, owner, box, junction_gap=1))


def test_vacancy_facets_end_at_a_void():
    x, owner, c, box = lattice("square", 4, 4, 0.37)
    v = 5
    keep = owner != v
    x, owner = x[keep], owner[keep] - (owner[keep] > v)
    facets = network(x, owner, box)
    assert len(facets) == 2 * 16 - 4
    counts = facet_counts(facets, 15)
    assert np.count_nonzero(counts == 3) == 4 and np.count_nonzero(counts == 4) == 11
    # each of the 4 corners of the hole ends two facets: kept, and flagged at that end only
    flags = np.array([f.junction for f in facets])
    assert np.count_nonzero(~flags.all(axis=1)) == 8
    assert np.count_nonzero(~flags) == 8
    for f, fl in zip(facets, flags, strict=True):
        if not fl.all():
            end = f.a if not fl[0] else f.b
            # the void end sits at a corner (+-D/2, +-D/2) of the removed particle
            rel = minimum_image(end - c[v], box)
            assert np.allclose(np.abs(rel), 0.5 * D, atol=RHO + RC)


@pytest.mark.parametrize("kind,nx,ny,phase,swap,angles", SQUARE + HEX)
def test_affine_field_gives_facet_strain_cos2theta(kind, nx, ny, phase, swap, angles):
    x, owner, c, box = lattice(kind, nx, ny, phase, swap=swap)
    facets = network(x, owner, box)
    du = x @ E.T
    dbox = EPS * box * np.array([1.0, -1.0])  # the cell deforms with the same E
    k = facet_kinematics(facets, x, du, c, c @ E.T, box, dbox=dbox)
    assert np.allclose(k["eps_L"] / EPS, np.cos(2 * k["theta"]), rtol=0, atol=1e-9)
    # an affine field shears the gap between the sides and nothing else: no slip is left
    if np.abs(np.sin(2 * k["theta"])).max() > 0.1:  # t·E·n = ε sin 2θ: the gap is sheared
        assert np.abs(k["jump"]).max() > 1e-3 * EPS
    assert np.allclose(k["jump"], k["gap_jump"], rtol=0, atol=1e-12 * EPS)
    assert np.allclose(k["omega"], k["jump"] / k["separation"], rtol=1e-14, atol=0)
    assert np.all(k["distance"] >= np.abs(k["separation"]) * (1 - 1e-14))


@pytest.mark.parametrize("kind,nx,ny,phase,swap,angles", SQUARE + HEX)
def test_rigid_translations_give_slip_sin2theta(kind, nx, ny, phase, swap, angles):
    x, owner, c, box = lattice(kind, nx, ny, phase, swap=swap)
    facets = network(x, owner, box)
    du = (c @ E.T)[owner]  # every particle moves rigidly with the affine motion of its centre
    dbox = EPS * box * np.array([1.0, -1.0])
    # centroids handed over in other periodic images than their nodes: must not matter
    rng = np.random.default_rng(1)
    c_img = c + rng.integers(-1, 2, size=c.shape) * box
    k = facet_kinematics(facets, x, du, c_img, c_img @ E.T, box, dbox=dbox)
    ref = np.sin(2 * k["theta"])
    # symmetric lattices: c_l - c_k is along n and the slip is exact; otherwise t is tilted by
    # delta from the lattice direction and omega/eps = sin 2theta + cos 2theta tan(delta)
    tol = 1e-9 if phase == 0.0 else np.tan(angle_tol(facets, phase)) + 1e-9
    assert np.all(np.abs(k["omega"] / EPS - ref) <= tol)
    assert np.allclose(k["omega_centroid"], k["omega"], rtol=0, atol=1e-9 * EPS)
    # omega does not depend on the orientation of t
    flipped = [dataclasses.replace(f, t=-f.t) for f in facets]
    k_flip = facet_kinematics(flipped, x, du, c_img, None, box, dbox=dbox)
    assert np.allclose(k_flip["omega"], k["omega"], rtol=1e-12, atol=0)
    assert "omega_centroid" not in k_flip


@pytest.mark.parametrize("kind,nx,ny,phase,swap,angles", SQUARE + HEX)
def test_contact_triangles_of_a_lattice(kind, nx, ny, phase, swap, angles):
    x, owner, c, box = lattice(kind, nx, ny, phase, rho=RHO if kind == "square" else 2 * RHO,
                               swap=swap)
    facets = network(x, owner, box)
    # centroids handed over in other images than their nodes: the same triangles
    c_img = c + np.random.default_rng(4).integers(-1, 2, size=c.shape) * box
    tri, img = contact_triangles(facets, x, c_img, box)
    if kind == "square":  # four-particle vertices only: no three particles touch mutually
        assert tri.shape == (0, 3)
        return
    # a hexagonal packing: the contact triangles are the 2N Delaunay triangles, tiling the cell
    n = c.shape[0]
    assert tri.shape == (2 * n, 3)
    X = wrap(c_img, box)[tri] + img * box
    e1, e2 = X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert np.isclose(area.sum(), box.prod(), rtol=1e-12)
    assert np.allclose(area, area[0], rtol=1e-12)
    strain = delaunay_strain(c_img, c_img @ E.T, box, EPS, tri, img)
    assert np.allclose(strain["strain"], 1.0, rtol=0, atol=1e-9)


def test_fit_amplitude_recovers_amplitude_within_ci():
    rng = np.random.default_rng(2)
    theta = rng.uniform(0, np.pi, 400)
    a_true, sigma = 0.7, 0.2
    for basis, f in [("sin", np.sin), ("cos", np.cos)]:
        y = a_true * f(2 * theta) + sigma * rng.standard_normal(theta.size)
        a, half, n = fit_amplitude(theta, y, basis)
        assert n == theta.size
        assert abs(a - a_true) < half
        # half-width ~ 1.97 sigma / sqrt(sum f^2), sum f^2 ~ n/2
        assert 0.8 < half / (1.97 * sigma / np.sqrt(n / 2)) < 1.25
    a, half, n = fit_amplitude([0.1, 0.5, np.nan], [1.0, np.nan, 2.0], np.sin)
    assert n == 1 and np.isfinite(a) and half == np.inf
    # weights: equal weights change nothing; a weight is a repeated observation
    y = a_true * np.sin(2 * theta) + sigma * rng.standard_normal(theta.size)
    assert np.allclose(fit_amplitude(theta, y, "sin", weights=np.full(theta.size, 3.0)),
                       fit_amplitude(theta, y, "sin"), rtol=1e-12, atol=0)
    twice = np.r_[theta, theta[:50]], np.r_[y, y[:50]]
    w = np.r_[np.full(50, 2.0), np.ones(theta.size - 50)]
    assert np.isclose(fit_amplitude(theta, y, "sin", weights=w)[0],
                      fit_amplitude(*twice, "sin")[0], rtol=1e-12)


def perturbed_lattice(nx, ny, amp, seed=3):
    rng = np.random.default_rng(seed)
    i, j = (a.ravel() for a in np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"))
    box = np.array([nx * 1.0, ny * 0.9])
    c = np.column_stack([i * 1.0, j * 0.9]) + amp * rng.uniform(-1, 1, (i.size, 2))
    return c + np.array([-0.3, 0.2]), box  # some centres outside the cell


@pytest.mark.parametrize("amp", [0.2, 0.0])  # 0.0: cocircular points of a perfect lattice
def test_periodic_delaunay_tiles_the_torus(amp):
    c, box = perturbed_lattice(5, 4, amp)
    tri, img = periodic_delaunay(c, box)
    n = c.shape[0]
    assert tri.shape == (2 * n, 3) and img.shape == (2 * n, 3, 2)
    res = delaunay_strain(c, c @ E.T, box, EPS, tri, img)
    assert np.all(res["area"] > 0)
    assert np.isclose(res["area"].sum(), box.prod(), rtol=1e-12)
    # each periodic triangle once: no two share the same vertex set up to a lattice shift
    key = {tuple(sorted(zip(t.tolist(), map(tuple, (s - s[np.argmin(t)]).tolist()),
                            strict=True))) for t, s in zip(tri, img, strict=True)}
    assert len(key) == 2 * n
    assert np.any(img != 0)  # triangles across the boundary are there


def test_delaunay_strain_affine_and_mean_identity():
    c, box = perturbed_lattice(5, 4, 0.2)
    tri, img = periodic_delaunay(c, box)
    res = delaunay_strain(c, c @ E.T, box, EPS, tri, img)
    assert np.allclose(res["strain"], 1.0, rtol=0, atol=1e-12)
    assert np.allclose(res["G"], E, rtol=0, atol=1e-14)
    assert abs(res["mean"] - 1) < 1e-12 and abs(res["mean_area"] - 1) < 1e-12
    assert res["std"] < 1e-12 and res["std_area"] < 1e-12
    # any non-affine dc: the area-weighted mean still equals the cell's strain exactly
    dc = c @ E.T + 1e-3 * np.random.default_rng(4).standard_normal(c.shape)
    res = delaunay_strain(c, dc, box, EPS, tri, img)
    assert abs(res["mean_area"] - 1) < 1e-9 and res["std"] > 0.1
