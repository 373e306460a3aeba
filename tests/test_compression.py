"""Compression protocol: Π(φ) against the monolith, resume after a kill, MPI, bad input."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import (
    difference_bound,
    gathered,
    lowest_eigenvalue_without,
    needs_ranks,
    remove_modes,
    rigid_modes,
    serial_hessian,
)
from mpi4py import MPI
from scipy.spatial import cKDTree

from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.packing import Packing
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

SMALL = PackingConfig(n=2, seed=2, n_omega=1 / 20, surface_spacing=0.1)


def _read(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_four_particles_follow_monolith_at_phi_1_5(tmp_path):
    rows = compress(SMALL, CompressionControl(target_phi=1.6), tmp_path / "run",
                    comm=MPI.COMM_SELF, progress=False, snapshots=[1.5], fields=True)
    phi = np.array([r["phi"] for r in rows])
    rel = np.array([r["pressure"] / r["pressure_monolith"] - 1 for r in rows])
    assert phi[-1] >= 1.6
    # every accepted state: SNES converged at atol and no negative eigenvalue
    assert all(r["snes_reason"] > 0 and r["residual_norm"] <= SMALL.atol for r in rows)
    assert all(r["negative_eigenvalues"] == 0 for r in rows)
    # the requirement (the paper: agreement within a few per cent)
    assert abs(np.interp(1.5, phi, rel)) < 0.05
    # the table on disk is the returned one
    disk = _read(tmp_path / "run" / "compression.csv")
    assert len(disk) == len(rows)
    assert float(disk[-1]["phi"]) == rows[-1]["phi"]
    # the snapshot is the first state at or past φ = 1.5
    import json

    with np.load(tmp_path / "run" / "snapshots" / "phi_1.500.npz") as f:
        snap = json.loads(str(f["row"]))
    first = next(r for r in rows if r["phi"] >= 1.5)
    assert snap["step"] == first["step"] and snap["phi"] == first["phi"]
    # the ParaView series holds every accepted state; its last step carries the final state:
    # the area average of the element pressure is the network pressure of the row
    from hydrogel_dolfinx.storage.paraview import read_back

    series = tmp_path / "run" / "fields" / "states_00000.pvd"
    assert series.read_text().count("<DataSet") == len(rows)
    last = read_back(series)
    p, c = last["points"], last["cells"]
    e1, e2 = p[c[:, 1]] - p[c[:, 0]], p[c[:, 2]] - p[c[:, 0]]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    mean = np.sum(area * last["cell_data"]["pressure"]) / area.sum()
    assert mean == pytest.approx(rows[-1]["pressure"], rel=1e-9)


def _cli(out, *extra):
    return [sys.executable, "-m", "hydrogel_dolfinx.cli", "compress", "--n", "2", "--seed", "2",
            "--n-omega", "1/20", "--surface-spacing", "0.1", "--target-phi", "1.35",
            "--out", str(out), "--quiet",
            "--no-progress", "--snapshots", "1.1,1.3", *extra]


def _checkpoint_rows(path: Path) -> int:
    import json

    if not path.exists():
        return 0
    try:
        with np.load(path) as f:
            return len(json.loads(str(f["rows"])))
    except Exception:  # being replaced right now
        return 0


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns serial subprocesses")
def test_resume_after_kill_reproduces_uninterrupted_csv(tmp_path):
    env = dict(os.environ)
    subprocess.run(_cli(tmp_path / "full"), check=True, env=env, capture_output=True)
    proc = subprocess.Popen(_cli(tmp_path / "cut"), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while _checkpoint_rows(tmp_path / "cut" / "checkpoint.npz") < 3:
        assert proc.poll() is None, "run ended before it could be interrupted"
        assert time.time() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    interrupted = _checkpoint_rows(tmp_path / "cut" / "checkpoint.npz")
    killed = json.loads((tmp_path / "cut" / "run.json").read_text())
    # the same command without --resume refuses to overwrite the run
    again = subprocess.run(_cli(tmp_path / "cut"), env=env, capture_output=True, text=True)
    assert again.returncode == 2 and "--resume" in again.stderr
    subprocess.run(_cli(tmp_path / "cut", "--resume"), check=True, env=env,
                   capture_output=True)
    full = _read(tmp_path / "full" / "compression.csv")
    cut = _read(tmp_path / "cut" / "compression.csv")
    assert 3 <= interrupted < len(full)
    # the killed invocation's time, kept to its last checkpoint, is added on resume
    resumed = json.loads((tmp_path / "cut" / "run.json").read_text())
    assert "wall_s" not in killed and killed["wall_s_running"] > 0
    assert "wall_s_running" not in resumed and resumed["interrupted_invocations"] == 1
    assert resumed["wall_s"] > killed["wall_s_running"]
    assert len(cut) == len(full)
    for a, b in zip(full, cut, strict=True):
        for key in a:
            if key.endswith("wall_s"):  # timings differ, states must not
                continue
            assert a[key] == b[key], (key, a[key], b[key])  # bit-identical states
    # snapshots: each is the first state at or past its φ, in both runs; the resumed run
    # keeps the ones saved before the kill and adds the later ones
    def snaps(run):
        out = {}
        for f in sorted((tmp_path / run / "snapshots").glob("*.npz")):
            with np.load(f) as d:
                out[f.stem] = json.loads(str(d["row"]))["step"]
        return out

    for phi in (1.1, 1.3):
        first = next(int(r["step"]) for r in full if float(r["phi"]) >= phi)
        assert snaps("full")[f"phi_{phi:.3f}"] == first
        assert snaps("cut")[f"phi_{phi:.3f}"] == first


@pytest.mark.parallel
@needs_ranks
def test_parallel_compression_equals_serial(tmp_path_factory):
    # a fixed step (min = max = step): the path cannot depend on iteration counts, which may
    # differ by round-off between partitions
    comm = MPI.COMM_WORLD
    base = comm.bcast(str(tmp_path_factory.mktemp("par")) if comm.rank == 0 else None)
    control = CompressionControl(target_pressure=None, target_phi=1.08, step=0.01,
                                 min_step=0.01, max_step=0.01, shear_eps=None)
    par = compress(SMALL, control, Path(base) / "par", comm=comm, progress=False)
    model = PackingModel.from_run(Path(base) / "par", comm=comm)
    X, u_par = gathered(model.V, model.u.x.array)
    checked = None
    if comm.rank == 0:  # the serial run once, on rank 0
        ser_dir = Path(base) / "ser"
        ser = compress(SMALL, control, ser_dir, comm=MPI.COMM_SELF, progress=False)
        serial = PackingModel.from_run(ser_dir, comm=MPI.COMM_SELF)
        try:  # a failure must reach every rank, not leave the others waiting
            checked = _compare_with_serial(par, ser, serial, X, u_par)
        except AssertionError as err:
            checked = f"serial comparison failed: {err}"
    checked = comm.bcast(checked, root=0)
    assert not isinstance(checked, str), checked
    ser_last, state = checked
    # and the serial state is an equilibrium on this partition too: its residual differs only
    # by the summation order (ε_mach × Σ|nodal terms| × √dofs ≈ 1e-13)
    model.scatter_state(*state)
    assert model.solver.assemble_residual().norm() <= ser_last + 1e-12


def _compare_with_serial(par, ser, serial, X, u_par):
    assert len(par) == len(ser) >= 3
    for a, b in zip(par, ser, strict=True):
        assert a["box_length"] == b["box_length"]  # the same cells: the same path
        assert a["n_contacts"] == b["n_contacts"] and a["negative_eigenvalues"] == 0
    # the final states: each solved to its own residual, so they may differ by a global
    # translation (a zero mode) and otherwise by at most (‖g₁‖ + ‖g₂‖)/λ, λ the lowest
    # non-translational eigenvalue of the serial Hessian
    dist, match = cKDTree(serial.X).query(X)
    assert dist.max() < 1e-12
    dofs = (2 * match[:, None] + np.arange(2)).ravel()
    H = serial_hessian(serial.solver)[dofs][:, dofs]
    Q = rigid_modes(X, np.zeros(len(X)), rotations=False)
    bound = difference_bound([par[-1]["residual_norm"], ser[-1]["residual_norm"]],
                             lowest_eigenvalue_without(H, Q))
    du = u_par.ravel() - serial.u.x.array.reshape(-1, 2)[match].ravel()
    assert np.linalg.norm(remove_modes(du, Q)) <= bound
    return ser[-1]["residual_norm"], (*serial.gather_state(), serial.box)


@pytest.mark.parametrize("n_omega, h", [(1 / 20, 0.07), (1 / 133, 0.07), (1 / 754, None)])
def test_default_resolution_keeps_two_swollen_spacings_in_the_range(n_omega, h):
    config = PackingConfig(n_omega=n_omega)
    stretch = np.sqrt(config.j0)
    assert config.contact_law.R == pytest.approx(0.6, rel=1e-12)
    if h is not None:
        assert config.surface_spacing == h
    assert config.contact_law.R >= 2.0 * stretch * config.surface_spacing * (1 - 1e-12)
    # given h only, R = 0.6 stays where it spans 6 dry and 2 swollen spacings, else R/h
    # grows to the smallest ratio that does; the stored values are the resolved ones
    for spacing in (0.05, 0.1):
        again = PackingConfig(n_omega=n_omega, surface_spacing=spacing).as_dict()
        assert again["contact_range"] == pytest.approx(
            max(0.6 / spacing, 6.0, 2.0 * stretch), rel=1e-12)


def test_bad_input_is_rejected_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="n must"):
        PackingConfig(n=1)
    with pytest.raises(ValueError, match="n_omega"):
        PackingConfig(n_omega=-1.0)
    with pytest.raises(ValueError, match="mesh too coarse"):
        PackingConfig(surface_spacing=0.3)
    with pytest.raises(ValueError, match="contact_range"):
        PackingConfig(n_omega=1 / 754, contact_range=2.0)
    # R = 6 h is 1.33 swollen spacings at J0 = 20.25: surfaces would interpenetrate
    with pytest.raises(ValueError, match="contact_range .* too short for n_omega"):
        PackingConfig(n_omega=1 / 754, surface_spacing=0.1, contact_range=6.0)
    with pytest.raises(ValueError, match="target_phi"):
        compress(SMALL, CompressionControl(target_phi=SMALL.j0), tmp_path / "a",
                 comm=MPI.COMM_SELF, progress=False)
    assert not (tmp_path / "a").exists()
    with pytest.raises(ValueError, match="target_pressure"):
        CompressionControl(target_pressure=-1.0)
    overlapping = Packing(
        centers=np.array([[5.0, 5.0], [7.0, 5.0]]), radii=np.array([1.0, 1.0]),
        species=np.array([0, 0]), box=np.array([20.0, 20.0]), stretch=np.sqrt(SMALL.j0),
    )
    with pytest.raises(ValueError, match="overlapping particles"):
        PackingModel(SMALL, MPI.COMM_SELF, packing=overlapping)


@pytest.mark.parametrize("name, h0", [("coarse", 0.1), ("default", 0.07), ("fine", 0.05),
                                      ("accurate", 0.035)])
def test_resolution_presets_keep_R_and_two_swollen_spacings(name, h0):
    from hydrogel_dolfinx.config import default_resolution

    for n_omega in (1 / 20, 1 / 133, 1 / 754):
        h, c = default_resolution(n_omega, resolution=name)
        config = PackingConfig(n_omega=n_omega, surface_spacing=h, contact_range=c)
        assert config.contact_law.R == pytest.approx(0.6, rel=1e-12)  # one contact law
        assert h <= h0
        assert config.contact_law.R >= 2 * np.sqrt(config.j0) * h * (1 - 1e-12)
    # exactly the former default's values, so that its saved runs resume under "coarse"
    assert default_resolution(1 / 133, resolution="coarse") == (0.1, 6.0)
    with pytest.raises(ValueError, match="resolution"):
        default_resolution(1 / 20, resolution="ultra")


def test_first_state_gets_the_long_relaxation_when_the_ordinary_budget_is_short(
        tmp_path, monkeypatch):
    # with a 3-iteration budget the ordinary relaxation of the jammed disks cannot converge;
    # the first state must still be reached (by the long relaxation) and be a minimum
    import hydrogel_dolfinx.protocols.compression as protocols

    class ShortBudget(PackingModel):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.solver.max_it = 3

    monkeypatch.setattr(protocols, "PackingModel", ShortBudget)
    lines = []
    rows = compress(SMALL, CompressionControl(target_phi=0.5), tmp_path / "run",
                    comm=MPI.COMM_SELF, progress=False, log=lines.append)
    assert len(rows) == 1
    assert rows[0]["snes_iterations"] > 3
    assert rows[0]["snes_reason"] > 0 and rows[0]["residual_norm"] <= SMALL.atol
    assert rows[0]["negative_eigenvalues"] == 0
    assert any("first state: relaxing up to" in line for line in lines)


def test_no_shear_compresses_without_measuring_mu(tmp_path, capsys):
    from hydrogel_dolfinx.cli import main

    out = tmp_path / "run"
    argv = ["compress", "--n", "2", "--seed", "2", "--n-omega", "1/20", "--target-phi", "1.1",
            "--out", str(out), "--quiet", "--no-progress", "--snapshots", "", "--no-shear"]
    assert main(argv) == 0
    rows = _read(out / "compression.csv")
    assert len(rows) > 2 and float(rows[-1]["phi"]) >= 1.1
    assert all(np.isnan(float(r["mu_linear"])) and np.isnan(float(r["mu_step"])) for r in rows)
    assert all(float(r["shear_wall_s"]) == 0.0 for r in rows)


def test_a_run_that_stops_short_says_where_without_a_traceback(tmp_path, capsys):
    from hydrogel_dolfinx.cli import main

    out = tmp_path / "run"
    argv = ["compress", "--n", "2", "--seed", "2", "--n-omega", "1/20", "--target-phi", "1.1",
            "--max-steps", "1", "--out", str(out), "--quiet", "--no-progress",
            "--snapshots", "", "--no-shear"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "compression stopped: max_steps at φ = " in err and "Traceback" not in err
    assert json.loads((out / "run.json").read_text())["status"] == "stopped: max_steps"
    assert len(_read(out / "compression.csv")) == 2  # the states reached are kept


@pytest.mark.slow
def test_sixteen_particles_on_the_default_mesh_follow_the_monolith(tmp_path):
    # the README's claim for every run: Π within about 2 % below the monolith for Π ≥ 0.5
    # (measured: at most 2.2 % below), and every state a converged minimum
    config = PackingConfig(n=4, seed=1, n_omega=1 / 133)
    rows = compress(config, CompressionControl(target_pressure=4.0), tmp_path / "run",
                    comm=MPI.COMM_SELF, progress=False)
    assert rows[-1]["pressure"] >= 4.0
    assert all(r["snes_reason"] > 0 and r["residual_norm"] <= config.atol for r in rows)
    assert all(r["negative_eigenvalues"] == 0 for r in rows)
    loaded = [r["pressure"] / r["pressure_monolith"] - 1 for r in rows if r["pressure"] >= 0.5]
    assert loaded and all(-0.025 < d < 0 for d in loaded)
