"""Rigid-disk stage: gradient of the overlap energy, and the jammed state it produces."""

import numpy as np

from hydrogel_dolfinx.jamming import _all_pairs, jam_disks, overlap_energy
from hydrogel_dolfinx.packing import bidisperse_grid


def test_overlap_gradient_taylor_across_boundary():
    rng = np.random.default_rng(5)
    box = np.array([6.0, 5.0])
    x = rng.uniform(-1, 7, (12, 2))  # unwrapped, pairs across the boundary
    radii = rng.uniform(0.8, 1.2, 12)
    pairs = _all_pairs(12)
    U0, g0, _, h = overlap_energy(x, radii, box, pairs)
    assert np.sum(h > 0) > 5  # many overlapping pairs
    d = rng.standard_normal(x.shape)
    hs = 1e-3 * 0.5 ** np.arange(5)
    r = [abs(overlap_energy(x + t * d, radii, box, pairs)[0] - U0 - t * np.sum(g0 * d))
         for t in hs]
    rates = np.log2(np.array(r[:-1]) / np.array(r[1:]))
    assert np.all(rates > 1.9), rates
    np.testing.assert_allclose(g0.sum(axis=0), 0.0, atol=1e-12)  # pair forces balance


def test_jammed_disks_have_the_requested_overlap():
    pk = bidisperse_grid(4, seed=1, j0=9.0, clearance=2.0, jitter=0.5)
    radii = pk.stretch * pk.radii
    jam = jam_disks(pk.centers, radii, pk.box, overlap=1e-2)
    assert abs(jam.mean_overlap - 1e-2) < 1e-3
    assert jam.energy_per_disk > 0 and jam.n_contacts >= pk.n_particles  # rigid network
    # 2D bidisperse packings jam near φ ≈ 0.84 (the known range 0.80–0.88 for small N)
    phi = np.pi * np.sum(radii**2) / np.prod(jam.box)
    assert 0.78 < phi < 0.9
