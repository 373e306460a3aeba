"""Binning of μ over runs (pure numpy): means, standard errors, excluded non-tangent states."""

import numpy as np
import pytest
from helpers import needs_ranks

from hydrogel_dolfinx.analysis.statistics import bin_by_pressure, tangent_states


def run(n_omega, pressure, mu_step, mu_linear):
    cols = {"pressure": np.asarray(pressure, float), "mu_step": np.asarray(mu_step, float),
            "mu_linear": np.asarray(mu_linear, float)}
    return {"config": {"n_omega": n_omega}, "columns": cols}


def test_tangent_states_need_both_routes_to_agree():
    c = run(0.05, [1, 2, 3, 4], [0.5, 0.5, np.nan, -0.2], [0.51, 0.6, 0.5, 0.5])["columns"]
    # 2 % apart: kept; 20 %: a rearrangement set off by the step; NaN: no step result
    assert tangent_states(c, agree=0.05).tolist() == [True, False, False, False]


def test_bins_mean_stderr_and_counts():
    runs = [run(0.05, [0.5, 1.5, 1.7], [0.2, 0.6, 0.7], [0.2, 0.6, 0.7]),
            run(0.05, [1.2, 1.9], [0.5, 9.0], [0.5, 0.4])]
    b = bin_by_pressure(runs, np.array([0.0, 1.0, 2.0]))
    assert [x["count"] for x in b] == [1, 3]
    assert b[1]["mean"] == pytest.approx(0.6)
    assert b[1]["stderr"] == pytest.approx(np.std([0.6, 0.7, 0.5], ddof=1) / np.sqrt(3))
    assert b[1]["excluded"] == 1 and b[0]["excluded"] == 0
    assert b[0]["stderr"] != b[0]["stderr"]  # one value: no standard error (NaN)


def test_binned_table_round_trips_as_plain_numbers(tmp_path):
    import csv

    from hydrogel_dolfinx.analysis.statistics import write_binned

    b = bin_by_pressure([run(0.05, [0.5, 0.7], [0.2, 0.3], [0.2, 0.3])], np.array([0.0, 1.0]))
    with open(write_binned(tmp_path / "e.csv", b)) as f:
        row = next(csv.DictReader(f))
    assert float(row["pressure_lo"]) == 0.0 and float(row["mean"]) == pytest.approx(0.25)


@pytest.mark.parallel
@needs_ranks
def test_groups_of_ranks_give_the_rows_of_serial_runs(tmp_path_factory):
    # on 2 ranks: two groups of one rank, one member each; the rows must be those of the same
    # runs made serially, to the last digit (the same computation on a one-rank communicator)
    import dataclasses
    from pathlib import Path

    from mpi4py import MPI

    from hydrogel_dolfinx.protocols.compression import compress
    from hydrogel_dolfinx.protocols.ensemble import members, run_members
    from hydrogel_dolfinx.protocols.stepping import CompressionControl
    from hydrogel_dolfinx.storage.rundir import read_table

    comm = MPI.COMM_WORLD
    base = Path(comm.bcast(str(tmp_path_factory.mktemp("ens")) if comm.rank == 0 else None))
    control = CompressionControl(target_pressure=None, target_phi=1.1, shear_eps=None)
    todo = members({"n": 2, "surface_spacing": 0.1}, [("1/20", 1 / 20)], [1, 2],
                   base / "groups")
    status = run_members(todo, control, comm, ranks_per_run=1)
    assert set(status.values()) == {"completed"} and len(status) == 2
    # each rank makes one member's serial reference (the other members' on other ranks)
    checked = "ok"
    for m in todo[comm.rank::comm.size]:
        ref = base / "serial" / m.path.name
        try:  # a failure must reach every rank, not leave the others waiting
            compress(dataclasses.replace(m.config), control, ref, comm=MPI.COMM_SELF,
                     progress=False, snapshots=(1.5, 1.73, 1.9, 2.1))
        except Exception as err:
            checked = f"{m.path.name}: serial run failed: {err}"
            continue
        a, b = read_table(m.path / "compression.csv"), read_table(ref / "compression.csv")
        same = len(a) == len(b) and all(
            x[k] == y[k] or (x[k] != x[k] and y[k] != y[k])
            for x, y in zip(a, b, strict=True) for k in x if not k.endswith("wall_s"))
        if not same:
            checked = f"{m.path.name}: rows differ from the serial run"
    outcomes = comm.allgather(checked)
    assert set(outcomes) == {"ok"}, outcomes
    # an existing ensemble resumes: every member is at its target, nothing is redone
    again = run_members(todo, control, comm, ranks_per_run=1)
    assert set(again.values()) == {"completed"}


def test_members_and_bad_group_sizes():
    from pathlib import Path

    from mpi4py import MPI

    from hydrogel_dolfinx.protocols.ensemble import members, run_members
    from hydrogel_dolfinx.protocols.stepping import CompressionControl

    todo = members({"n": 2}, [("1/20", 0.05), ("1/133", 1 / 133)], [3, 4], Path("out"))
    assert [(m.config.seed, m.config.n_omega) for m in todo] == [
        (3, 0.05), (3, 1 / 133), (4, 0.05), (4, 1 / 133)]
    assert todo[1].path == Path("out/n2_nomega1_133_seed3")
    with pytest.raises(ValueError, match="ranks_per_run"):
        run_members(todo, CompressionControl(), MPI.COMM_SELF, ranks_per_run=2)


@pytest.mark.parametrize("order", [1, -1])
def test_each_member_derives_its_own_mesh(order):
    """The surface spacing the user left unset follows each member's swelling, in any order
    of the NΩ list: 1/754 needs h = R/(2√J0) < 0.07, the others keep the preset's 0.07."""
    from pathlib import Path

    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.protocols.ensemble import members

    listed = [("1/20", 1 / 20), ("1/754", 1 / 754)][::order]
    got = {m.config.n_omega: m.config for m in members({"n": 2}, listed, [1], Path("o"))}
    for value in (1 / 20, 1 / 754):
        alone = PackingConfig(n=2, n_omega=value)
        assert (got[value].surface_spacing, got[value].contact_range) == (
            alone.surface_spacing, alone.contact_range)
    assert got[1 / 20].surface_spacing == 0.07 > got[1 / 754].surface_spacing


def test_ensemble_command_checks_every_n_omega_before_any_run(tmp_path, capsys):
    # R/h = 6 spans two swollen spacings for 1/20 but not for 1/754: named, with its NΩ
    from hydrogel_dolfinx.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["ensemble", "--n", "2", "--seeds", "1", "--n-omega", "1/20,1/754",
              "--contact-range", "6", "--out", str(tmp_path / "ens")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "--contact-range (with --n-omega 1/754)" in err
    assert not (tmp_path / "ens").exists()


@pytest.mark.parametrize("status,redone", [("completed", False), ("failed: step below min_step",
                                           False), ("stopped: max_steps", False),
                                           ("running", True)])
def test_launch_redoes_only_interrupted_runs(tmp_path, monkeypatch, status, redone):
    """A run that ended by itself is a result; only an interrupted one ("running") resumes."""
    import json
    import subprocess

    from hydrogel_dolfinx.protocols import ensemble

    calls = []
    monkeypatch.setattr(subprocess, "run", lambda cmd, **kw: calls.append(cmd))
    path = tmp_path / "member"
    path.mkdir()
    (path / "run.json").write_text(json.dumps({"status": status}))
    assert ensemble.launch(tmp_path, 2, "1/133", 1, 1.0, name="member") == path
    assert bool(calls) == redone
    if redone:
        assert "--resume" in calls[0]
