"""Run directories a user can trust: extending a finished run, refusing parameters that would
change its states, clear errors for damaged files, and continuing from a snapshot."""

import json
import shutil

import numpy as np
import pytest
from mpi4py import MPI

from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress
from hydrogel_dolfinx.storage.rundir import RunDirectory, RunFileError, read_table

CONFIG = PackingConfig(n=2, seed=2, n_omega=1 / 20, surface_spacing=0.1)
SHORT = CompressionControl(target_pressure=None, target_phi=1.1, shear_eps=None)


def _same(a: dict, b: dict) -> bool:
    """Rows equal in every column but the wall times (NaN equals NaN)."""
    keys = [k for k in a if not k.endswith("wall_s")]
    return set(keys) <= set(b) and all(
        a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]) for k in keys)


def _run(out, control=SHORT, **kwargs):
    return compress(CONFIG, control, out, comm=MPI.COMM_SELF, progress=False, **kwargs)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run (files only: every test works on its own copy)."""
    out = tmp_path_factory.mktemp("runs") / "finished"
    _run(out, snapshots=[1.02, 1.05])
    return out


@pytest.fixture
def run(finished, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(finished, copy)
    return copy


def test_a_finished_run_extends_to_a_higher_target(run):
    import time

    before = read_table(run / "compression.csv")
    first_wall = json.loads((run / "run.json").read_text())["wall_s"]
    longer = CompressionControl(target_pressure=None, target_phi=1.2, shear_eps=None)
    t0 = time.perf_counter()
    rows = _run(run, longer, resume=True)
    extension = time.perf_counter() - t0
    assert rows[-1]["phi"] >= 1.2 and len(rows) > len(before)
    after = read_table(run / "compression.csv")
    assert all(_same(old, new) for old, new in zip(before, after, strict=False))
    info = json.loads((run / "run.json").read_text())
    assert info["parameters"]["control"]["target_phi"] == 1.2
    assert info["extended"][0]["from"]["control"]["target_phi"] == 1.1
    # the run's wall time is the total of its invocations, not the last one's
    assert first_wall < info["wall_s"] <= first_wall + extension


def test_counters_in_run_json_add_up_over_resumes(run):
    # the rejected steps' work: totals over every invocation of the run
    def counts():
        info = json.loads((run / "run.json").read_text())
        return info.get("rejected_steps", 0), info.get("rejected_iterations", 0)

    steps, iterations = counts()
    for _ in range(2):
        d = RunDirectory(run, table="compression", config=CONFIG, control=SHORT, resume=True,
                         comm=MPI.COMM_SELF)
        d.add_to_json(rejected_steps=1, rejected_iterations=40)
    assert counts() == (steps + 2, iterations + 80)


def test_parameters_that_change_states_are_refused_on_resume(run):
    other = CompressionControl(target_pressure=None, target_phi=1.2, shear_eps=None, step=0.02)
    with pytest.raises(ValueError, match=r"--step \(saved 0.01, given 0.02\)"):
        _run(run, other, resume=True)
    with pytest.raises(ValueError, match="--contact-strength"):
        compress(PackingConfig(n=2, seed=2, n_omega=1 / 20, surface_spacing=0.1,
                               contact_strength=2.0), SHORT, run, comm=MPI.COMM_SELF,
                 progress=False, resume=True)


def test_a_run_written_before_newer_parameters_resumes(run):
    # schema 1: no version, and none of the parameters added since (defaults fill them)
    info = json.loads((run / "run.json").read_text())
    del info["schema"]
    for key in ("newton_iterations", "resolution", "core_particles", "core_radius",
                "core_n_omega", "roundoff"):
        del info["parameters"]["config"][key]
    for key in ("rearrangement_steps", "rearrangement_iterations"):
        del info["parameters"]["control"][key]
    (run / "run.json").write_text(json.dumps(info))
    # before the Newton budget was a parameter, runs had 40 iterations per phase: resumed with
    # today's default they would continue differently, so that is refused, naming it
    # (the same for the solver's handling of round-off: runs before it were plain)
    with pytest.raises(ValueError, match=r"--newton-iterations \(saved 40, given 100\); "
                       r"--roundoff \(saved 'plain', given 'resolved'\)"):
        _run(run, resume=True)
    as_before = PackingConfig(n=2, seed=2, n_omega=1 / 20, surface_spacing=0.1,
                              newton_iterations=40, roundoff="plain")
    rows = compress(as_before, SHORT, run, comm=MPI.COMM_SELF, progress=False, resume=True)
    assert rows[-1]["phi"] >= 1.1


def test_a_damaged_run_json_names_the_file(run):
    (run / "run.json").write_text('{"parameters": {')
    with pytest.raises(RunFileError, match=r"run\.json is damaged .*holds \d+ rows"):
        _run(run, resume=True)


def test_a_damaged_checkpoint_names_the_file_and_what_can_be_recovered(run):
    table = read_table(run / "compression.csv")
    (run / "checkpoint.npz").write_bytes(b"PK\x03\x04 not a zip any more")
    with pytest.raises(RunFileError) as err:
        _run(run, resume=True)
    message = str(err.value)
    assert "checkpoint.npz is damaged" in message
    assert f"intact with {len(table)} rows" in message
    assert "phi_1.020 (row" in message and "--from-snapshot" in message
    # continue from the snapshot: its row and the ones before it are kept, then new ones
    with np.load(run / "snapshots" / "phi_1.050.npz") as f:
        step = json.loads(str(f["row"]))["step"]
    rows = _run(run, resume=True, from_snapshot="phi_1.050")
    assert all(_same(a, b) for a, b in zip(table[: step + 1], rows[: step + 1], strict=True))
    assert rows[-1]["phi"] >= 1.1 and rows[step + 1]["step"] == step + 1


def test_a_state_is_named_by_its_file_its_run_or_the_runs_snapshots_folder(tmp_path):
    from hydrogel_dolfinx.protocols.compression import run_and_state

    run = tmp_path / "run"
    snapshot = run / "snapshots" / "phi_1.900.npz"
    assert run_and_state(run, 1.9) == (run, snapshot)
    assert run_and_state(run / "snapshots", 1.9) == (run, snapshot)
    assert run_and_state(snapshot, 2.5) == (run, snapshot)  # a file: φ plays no part
    assert run_and_state(run / "checkpoint.npz", 2.5) == (run, run / "checkpoint.npz")
