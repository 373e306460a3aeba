"""Every demo runs (in its short CI form) under mpiexec, and serially in the slow suite, and
the numbers it computes hold what the demo claims."""

import os
import runpy
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.protocols.compression import snapshots_at

DEMOS = Path(__file__).resolve().parents[1] / "demos"


def _check_compress(g: dict) -> None:
    rows, atol = g["rows"], g["config"].atol
    assert rows[-1]["pressure"] >= g["TARGET_PRESSURE"]
    # every row is a converged minimum
    assert all(r["snes_reason"] > 0 and r["residual_norm"] <= atol for r in rows)
    assert all(r["negative_eigenvalues"] == 0 for r in rows)
    # the claim printed: above jamming Π follows the monolith within a few per cent (the
    # paper's criterion; the 5 % of the four-particle test in test_compression)
    loaded = [r for r in rows if r["pressure_monolith"] > 0.5]
    assert loaded and all(abs(r["pressure"] / r["pressure_monolith"] - 1) < 0.05 for r in loaded)


def _check_shear_modulus(g: dict) -> None:
    from hydrogel_dolfinx.analysis.statistics import tangent_states

    for r in g["runs"]:
        c = r["columns"]
        tangent = tangent_states(c)
        assert tangent.any()
        # μ here is the network stress's response only (the contact layer's share left out),
        # so no bound holds state by state near jamming: this demo once measured μ = −0.15
        # by both routes at Π = 0.49. The 746 tangent states of the 36-particle ensemble lay
        # in 0.03–0.77 and rise with Π; loaded (Π ≥ 1) states are asserted inside (0, 1)
        loaded = tangent & (c["pressure"] >= 1.0)
        assert loaded.any()
        assert np.all((c["mu_linear"][loaded] > 0) & (c["mu_linear"][loaded] < 1))


def _check_local_pressure(g: dict) -> None:
    n = g["numbers"]
    # the area average of the particle pressures is the network pressure: an identity
    assert n["pressure_particles"] == pytest.approx(n["pressure"], rel=1e-10)
    assert n["n_facets"] > 0 and n["pressure"] > 0


def _check_facet_slip(g: dict) -> None:
    n = g["numbers"]
    # the area-weighted Delaunay strain is the cell strain, exactly
    assert n["delaunay_mean_area"] == pytest.approx(1.0, abs=1e-9)
    assert n["n_fit"] > 0 and np.isfinite(n["slip_A"]) and np.isfinite(n["strain_B"])


def _check_facet_angles(g: dict) -> None:
    assert g["rows"] and not g["missing"]
    for _, s in g["rows"]:
        assert s["pressure_particles"] == pytest.approx(s["pressure"], rel=1e-10)
        assert s["delaunay_mean_area"] == pytest.approx(1.0, abs=1e-9)


CHECKS = {"compress.py": _check_compress, "shear_modulus.py": _check_shear_modulus,
          "local_pressure.py": _check_local_pressure, "facet_slip.py": _check_facet_slip,
          "facet_angles.py": _check_facet_angles}


# the three analyses of a state share one 4-particle packing in their CI form (each demo
# accepts a run folder); the serial CI runs in the slow suite compress their own
STATE_DEMOS = ("local_pressure.py", "facet_slip.py", "facet_angles.py")
SHARED = PackingConfig(n=2, seed=2, n_omega=1 / 20, surface_spacing=0.1)  # the coarse mesh
SHARED_PHIS = (1.5, 1.6, 1.9)  # CI φ: facet_angles 1.5 and 1.9, local_pressure 1.6, facet_slip 1.9


@pytest.fixture(scope="module")
def shared_run(tmp_path_factory) -> str:
    comm = MPI.COMM_WORLD
    base = comm.bcast(str(tmp_path_factory.mktemp("shared")) if comm.rank == 0 else None)
    run = Path(base) / "run"
    # as the demos compress in CI mode: steps of at most 0.05 in ln L, cut further when hard
    snapshots_at(SHARED, SHARED_PHIS, run, comm=comm, max_step=0.05, min_step=1e-5,
                 saddle_retries=5)
    return str(run)


def _run_demo(name: str, out: str, monkeypatch, ci: bool, argv=()) -> dict:
    if ci:
        monkeypatch.setenv("CI", "1")
    else:
        monkeypatch.delenv("CI", raising=False)
    monkeypatch.setenv("HYDROGEL_DEMO_OUT", os.path.join(out, name))
    monkeypatch.setattr("sys.argv", [name, *argv])
    return runpy.run_path(str(DEMOS / name), run_name="__main__")


def _check_ci_form(name: str, tmp_path_factory, monkeypatch, argv=()) -> None:
    comm = MPI.COMM_WORLD
    out = comm.bcast(str(tmp_path_factory.mktemp("demo")) if comm.rank == 0 else None)
    g = _run_demo(name, out, monkeypatch, ci=True, argv=argv)
    comm.barrier()
    if comm.rank == 0:  # the demos report on rank 0
        CHECKS[name](g)
        assert any(p.suffix == ".png" for p in Path(out, name).rglob("*"))


@pytest.mark.parallel
@pytest.mark.skipif(MPI.COMM_WORLD.size < 2, reason="the default suite runs the demos under "
                    "mpiexec (make test-parallel); serially in the slow suite")
@pytest.mark.parametrize("name", list(CHECKS))
def test_demo_runs_under_mpiexec(name, tmp_path_factory, monkeypatch, request):
    argv = [request.getfixturevalue("shared_run")] if name in STATE_DEMOS else []
    _check_ci_form(name, tmp_path_factory, monkeypatch, argv)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CHECKS))
def test_demo_runs_serially(name, tmp_path_factory, monkeypatch):
    _check_ci_form(name, tmp_path_factory, monkeypatch)


@pytest.mark.slow
@pytest.mark.parallel
@pytest.mark.parametrize("name", ["compress.py", "shear_modulus.py", "local_pressure.py"])
def test_demo_at_full_size(name, tmp_path_factory, monkeypatch):
    comm = MPI.COMM_WORLD
    out = comm.bcast(str(tmp_path_factory.mktemp("demo")) if comm.rank == 0 else None)
    g = _run_demo(name, out, monkeypatch, ci=False)
    if comm.rank == 0:
        CHECKS[name](g)
