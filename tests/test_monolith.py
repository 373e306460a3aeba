"""Analytic monolith (Cauchy stresses) against the paper's numbers, and the FE block demo."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from hydrogel_dolfinx import monolith as mono

EPS = np.finfo(float).eps
PAPER_J0 = {1 / 20: "4.00762", 1 / 133: "8.99301", 1 / 754: "20.2519"}
DEMO = Path(__file__).resolve().parents[1] / "demos" / "monolith.py"


def j_at_pressure(pressure: float, n_omega: float) -> float:
    """J < J0 with Π(J) = pressure (Π rises monotonically from 0 at J0 as J falls, χ = 0)."""
    j0 = mono.free_swelling_ratio(n_omega)
    return brentq(lambda J: float(mono.osmotic_pressure(J, n_omega)) - pressure,
                  1 + 1e-12, j0, xtol=1e-14)


@pytest.mark.parametrize("n_omega", PAPER_J0)
def test_free_swelling_matches_paper_digits(n_omega):
    # the paper prints 6 significant digits
    assert f"{mono.free_swelling_ratio(n_omega):.6g}" == PAPER_J0[n_omega]


def test_free_swelling_with_chi_is_stationary_energy():
    n_omega, chi = 1 / 133, 0.4
    j0 = mono.free_swelling_ratio(n_omega, chi)
    assert abs(mono.mean_stress(j0, n_omega, chi)) < 1e-12

    def w(J):
        return float(mono.energy_density(J, n_omega, chi))

    def central(J, h):
        return (w(J + h) - w(J - h)) / (2 * h)

    h = 1e-4 * j0
    # error of the central difference: truncation h²/6 |W'''| (W'' = K/J, so W''' from a
    # difference of K/J) plus round-off ≈ 2 eps |W| / h; a factor 2 covers the estimate itself
    k_over_j = [float(mono.compression_modulus(J, n_omega, chi)) / J for J in (j0 + h, j0 - h)]
    w3 = (k_over_j[0] - k_over_j[1]) / (2 * h)
    tol = 2 * (h**2 / 6 * abs(w3) + 2 * EPS * abs(w(j0)) / h)
    assert abs(central(j0, h)) <= tol
    # the check has teeth: 1 % away from J0 the derivative is far above tol and equals s(J)
    J = 1.01 * j0
    assert abs(central(J, h)) > 1e3 * tol
    assert central(J, h) == pytest.approx(float(mono.mean_stress(J, n_omega, chi)), abs=tol)


@pytest.mark.parametrize("n_omega", PAPER_J0)
def test_compression_modulus_at_free_swelling_is_about_two(n_omega):
    # paper: K ≈ 2 NkT at free swelling, 1.9–2.0 over the three networks
    K = mono.compression_modulus(mono.free_swelling_ratio(n_omega), n_omega)
    assert 1.85 < K < 2.0


@pytest.mark.parametrize("n_omega", [1 / 133, 1 / 754])
@pytest.mark.parametrize("pressure", [4.0, 5.0, 6.0, 8.0, 10.0])
def test_pressure_over_modulus_plateau(n_omega, pressure):
    # the paper's claim "Π/K ≈ 0.4 above Π = 4 NkT" has one significant digit, i.e. it means
    # 0.4 ± 0.05; it is made for the two softer networks (for NΩ = 1/20 the ratio stays ≈ 0.3)
    J = j_at_pressure(pressure, n_omega)
    ratio = pressure / mono.compression_modulus(J, n_omega)
    assert 0.35 <= ratio <= 0.45


@pytest.mark.parametrize("J", [1.3, 2.0, 5.0, 20.0])
def test_shear_modulus(J):
    assert mono.shear_modulus(J, d=2) == 1.0
    assert mono.shear_modulus(J, d=3) == pytest.approx(J ** (-1 / 3), rel=1e-15)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("chi", [0.0, 0.4])
@pytest.mark.parametrize("n_omega", [1 / 20, 1 / 754])
@pytest.mark.parametrize("j_factor", [0.3, 1.0, 2.0])
def test_compression_modulus_is_j_ds_dj(d, chi, n_omega, j_factor):
    j0 = mono.free_swelling_ratio(n_omega, chi, d)
    J = 1 + j_factor * (j0 - 1)  # keeps J > 1 for every factor
    h = 1e-5 * (J - 1)  # relative to the distance from the dry state, where s is singular
    ds = (mono.mean_stress(J + h, n_omega, chi, d) - mono.mean_stress(J - h, n_omega, chi, d))
    # truncation (h/(J−1))² ≈ 1e-10, round-off ≈ eps·|s terms|/h ≲ 1e-9 relative to K
    assert J * ds / (2 * h) == pytest.approx(mono.compression_modulus(J, n_omega, chi, d),
                                             rel=1e-7)


def test_invalid_parameters_are_named():
    j0 = mono.free_swelling_ratio(1 / 20)
    with pytest.raises(ValueError, match="n_omega"):
        mono.free_swelling_ratio(0.0)
    with pytest.raises(ValueError, match="n_omega"):
        mono.mean_stress(2.0, -1 / 20)
    with pytest.raises(ValueError, match="phi"):
        mono.j_from_phi(j0, 1 / 20)
    with pytest.raises(ValueError, match="phi"):
        mono.j_from_phi(1.01 * j0, 1 / 20)
    with pytest.raises(ValueError, match="phi"):
        mono.j_from_phi(0.0, 1 / 20)
    with pytest.raises(ValueError, match="phi"):
        mono.j_from_phi(-1.0, 1 / 20)
    with pytest.raises(ValueError, match="dimension d"):
        mono.mean_stress(2.0, 1 / 20, d=4)
    with pytest.raises(ValueError, match="J must be > 1"):
        mono.mean_stress(1.0, 1 / 20)


@pytest.mark.parametrize("chi", [0.0, 0.4])
def test_phi_j_round_trip(chi):
    n_omega = 1 / 133
    j0 = mono.free_swelling_ratio(n_omega, chi)
    phi = j0 * np.array([1e-4, 0.1, 0.5, 0.9, 0.999])
    J = mono.j_from_phi(phi, n_omega, chi)
    np.testing.assert_allclose(mono.phi_from_j(J, n_omega, chi), phi, rtol=4 * EPS)
    Js = np.array([1.5, 3.0, 50.0])
    np.testing.assert_allclose(mono.j_from_phi(mono.phi_from_j(Js, n_omega, chi), n_omega, chi),
                               Js, rtol=4 * EPS)


def test_pressure_phi_figure(tmp_path):
    from hydrogel_dolfinx.plots.curves import phi_at_pressure, pressure_phi_figure

    phi = np.array([1.2, 1.6, 2.0])
    runs = [
        {"n_omega": n, "phi": phi, "pressure": mono.osmotic_pressure(mono.j_from_phi(phi, n), n),
         "label": f"run {k}"}
        for k, n in enumerate([1 / 20, 1 / 133, 1 / 133])
    ]
    runs.append({"n_omega": 1 / 754, "phi": [0.8, 0.9], "pressure": [0.0, 0.0],
                 "label": "unjammed"})
    path = pressure_phi_figure(tmp_path / "sub" / "p_phi.png", runs, [1 / 20, 1 / 133])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the curve end point: Π(J0/φ) returns the requested pressure
    phi_end = phi_at_pressure(10.0, 1 / 133)
    assert mono.osmotic_pressure(mono.j_from_phi(phi_end, 1 / 133), 1 / 133) == pytest.approx(
        10.0, rel=1e-12)
    with pytest.raises(ValueError, match="not reached"):
        phi_at_pressure(10.0, 10.0)  # Π ~ −ln(J − 1)/NΩ stays small for a stiff network


# ----------------------------------------------------------------- FE block demo


def load_demo():
    spec = importlib.util.spec_from_file_location("demo_monolith", DEMO)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_demo_errors(results):
    # P1 reproduces the affine exact solution, so Π is exact to solver precision (atol 1e-11);
    # K carries the O(h²) = 1e-8 error of the central difference with relative step h = 1e-4
    # (plus round-off amplified by 1/(2h)); μ = Δσ_s/(2ε) equals 1/(1 − ε²) = 1 + 1e-8 exactly
    assert np.all(results["Pi_rel_error"] <= 1e-8)
    assert np.all(results["K_rel_error"] <= 1e-5)
    assert np.all(np.abs(results["mu_fe"] - 1.0) <= 1e-6)
    np.testing.assert_array_equal(results["mu_exact"], 1.0)


def test_demo_serial(tmp_path):
    from mpi4py import MPI

    demo = load_demo()
    out = tmp_path / "monolith_block.csv"
    results = demo.main(comm=MPI.COMM_SELF, output=out)
    check_demo_errors(results)
    table = np.loadtxt(out, delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_allclose(table[:, 0], results["phi"])


@pytest.mark.parallel
def test_demo_parallel(tmp_path):
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    demo = load_demo()
    phis = demo.PHIS
    results = demo.main(phis, comm=comm, output=None)  # collective: every rank calls it
    check_demo_errors(results)
    for other in comm.allgather(results):
        for key, value in results.items():
            np.testing.assert_array_equal(other[key], value)
    # the same states on one rank: only the summation order differs. Π agrees to a few ulp of
    # the stress; K and μ divide stress differences by 2h = 2ε = 2e-4, which amplifies that
    # round-off (≈ 1e-15 of σ) to ≈ 1e-11 relative
    serial = demo.main(phis, comm=MPI.COMM_SELF, output=None)
    np.testing.assert_allclose(results["Pi_fe"], serial["Pi_fe"], rtol=1e-13)
    np.testing.assert_allclose(results["K_fe"], serial["K_fe"], rtol=1e-10)
    np.testing.assert_allclose(results["mu_fe"], serial["mu_fe"], rtol=1e-10)
