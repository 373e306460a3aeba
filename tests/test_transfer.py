"""State transfer between meshes of one packing, and matching a target pressure."""

import numpy as np
import pytest
from mpi4py import MPI

from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress
from hydrogel_dolfinx.protocols.pressure import match_pressure
from hydrogel_dolfinx.transfer import carry

COARSE = PackingConfig(n=2, seed=3, n_omega=1 / 20, surface_spacing=0.1)
FINE = PackingConfig(n=2, seed=3, n_omega=1 / 20, surface_spacing=0.07, contact_range=0.6 / 0.07)


def test_carry_reproduces_affine_fields_up_to_the_chord_gap():
    # an affine field per particle (x = G X + c_k) is reproduced exactly inside the source's
    # dry polygon; a target node between a chord and the circle takes the value at its
    # projection on the chord, off by |G − I| × its distance to it, at most the sagitta
    # r (1 − cos(h/2r)) ≈ h²/8r of the source's edges
    source = PackingModel(COARSE, MPI.COMM_SELF)
    target = PackingModel(FINE, MPI.COMM_SELF)
    G = np.array([[1.7, 0.2], [-0.1, 2.1]])
    shift = np.array([[0.3, -0.2], [0.0, 0.5], [-0.4, 0.1], [0.2, 0.2]])
    for model in (source, target):
        x = model.X @ G.T + shift[model.particle_of_dof]
        model.set_state((x - model.X).ravel(), model.box)
    expected = target.u.x.array.copy()
    got = carry(source, target)
    r = np.min(source.packing.radii)
    h = COARSE.surface_spacing
    sagitta = r * (1 - np.cos(h / (2 * r)))
    norm = np.linalg.norm(G - np.eye(2), 2)
    error = np.linalg.norm((got - expected).reshape(-1, 2), axis=1)
    assert error.max() <= norm * sagitta * (1 + 1e-9)
    # inside the circle inscribed in the source polygon the interpolation is exact
    c = target.packing.centers[target.particle_of_dof]
    radius = target.packing.radii[target.particle_of_dof]
    inscribed = np.linalg.norm(target.X - c, axis=1) < (radius - sagitta) * (1 - 1e-9)
    assert inscribed.mean() > 0.5 and error[inscribed].max() < 1e-12


def test_match_pressure_reaches_the_target(tmp_path):
    out = tmp_path / "run"
    compress(COARSE, CompressionControl(target_pressure=1.0, shear_eps=None), out,
             comm=MPI.COMM_SELF, progress=False)
    model = PackingModel.from_run(out, comm=MPI.COMM_SELF)
    start = model.observables()["pressure"]
    target = 1.1 * start
    match = match_pressure(model, target, tol=1e-4)
    assert match.converged and match.rescales >= 1
    assert model.observables()["pressure"] == pytest.approx(target, rel=1e-4)
    assert match.pressure == model.observables()["pressure"]
    with pytest.raises(ValueError, match="target pressure"):
        match_pressure(model, -1.0)
