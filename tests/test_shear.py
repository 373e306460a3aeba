"""Shear modulus by strain step and by linear response: monolith, agreement, linearity,
objectivity."""

import numpy as np
import pytest
from mpi4py import MPI

from hydrogel_dolfinx.analysis.shear import PackingStrain, shear_modulus_linear, shear_modulus_step
from hydrogel_dolfinx.block import Block
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress


@pytest.mark.parallel
@pytest.mark.parametrize("phi", [1.2, 2.5])
def test_block_shear_modulus_is_one_by_both_routes(phi):
    block = Block(1 / 20, phi, comm=MPI.COMM_WORLD)
    # the step route has the exact O(ε²) error μ = 1/(1 − ε²) of the neo-Hookean part
    assert abs(shear_modulus_step(block, 1e-4).mu - 1.0) < 1e-6
    assert abs(shear_modulus_linear(block).mu - 1.0) < 1e-6
    # the state is left as found
    assert abs(block.measurement().shear_stress) < 1e-10


def test_stretch_ratio_of_an_affine_strain():
    """The affinely strained block has F = √J diag(1 + e, 1 − e) in every cell: λ₁/λ₂ is
    (1 + e)/(1 − e) exactly (to round-off in the SVD), and 1 before the strain."""
    block = Block(1 / 133, 1.5, n=4)
    ratios = block.probe.stretch_ratios()
    assert np.abs(ratios - 1.0).max() < 1e-6  # the equilibrium, homogeneous to the solver tol
    e = 0.2
    block.strain(e)
    expected = (1 + e) / (1 - e)
    assert np.abs(block.probe.stretch_ratios() / expected - 1.0).max() < 1e-6
    assert block.probe.max_stretch_ratio() == pytest.approx(expected, rel=1e-6)


@pytest.fixture(scope="module")
def jammed_run(tmp_path_factory):
    """A jammed packing on the coarse mesh (these tests check the mechanics, not the
    resolution); shared as files, each test builds its own model."""
    config = PackingConfig(n=2, seed=2, n_omega=1 / 20, surface_spacing=0.1)
    out = tmp_path_factory.mktemp("shear") / "run"
    compress(config, CompressionControl(target_pressure=2.0, shear_eps=None), out,
             comm=MPI.COMM_SELF, progress=False)
    return out


@pytest.fixture
def jammed(jammed_run):
    return PackingModel.from_run(jammed_run, comm=MPI.COMM_SELF)


def test_packing_routes_agree_and_step_is_linear(jammed):
    target = PackingStrain(jammed)
    mu_lin = shear_modulus_linear(target).mu
    assert 0.0 < mu_lin < 1.0  # below the monolith (facet slip), above zero (jammed)
    # the step route differs from the tangent by O(ε) while the response is smooth; 5ε bounds
    # it with margin, 1e-6 is the solver tolerance's share. The cut-off leaves a jump in V''
    # at rc, so the response is smooth only until the set of pairs within rc changes: on the
    # default mesh (h = 0.07) this packing gave 1.2ε for ε ≤ 1e-5 but 24ε at ε = 1e-4, so
    # only ε ≤ 1e-5 is checked, here on the coarse mesh
    for eps in (1e-6, 1e-5):
        mu = shear_modulus_step(target, eps).mu
        assert abs(mu / mu_lin - 1.0) < 5 * eps + 1e-6, (eps, mu, mu_lin)
    # measuring did not move the state
    assert jammed.solver.assemble_residual().norm() <= jammed.config.atol


def test_rotated_packing_gives_same_modulus(jammed):
    """Rotating the equilibrium by 90° (a square cell maps onto itself) is again an
    equilibrium (W is objective, the contact depends on distances), so μ must not change."""
    target = PackingStrain(jammed)
    mu = shear_modulus_linear(target).mu
    u0, box = jammed.get_state()
    x = jammed.positions()
    rotated = np.column_stack([x[:, 1], -x[:, 0]])
    jammed.set_state((rotated - jammed.X).ravel(), box[::-1])
    try:
        assert jammed.solver.assemble_residual().norm() < 10 * jammed.config.atol
        mu_rot = shear_modulus_linear(PackingStrain(jammed)).mu
    finally:
        jammed.set_state(u0, box)
    assert mu_rot == pytest.approx(mu, rel=1e-6)
