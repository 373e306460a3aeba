"""Every demo runs (in its short CI form), serially and under mpiexec."""

import os
import runpy
from pathlib import Path

import pytest
from mpi4py import MPI

DEMOS = Path(__file__).resolve().parents[1] / "demos"


@pytest.mark.parallel
@pytest.mark.parametrize("name", ["compress.py", "shear_modulus.py", "local_pressure.py",
                                  "facet_slip.py", "facet_angles.py"])
def test_demo_runs(name, tmp_path_factory, monkeypatch):
    comm = MPI.COMM_WORLD
    out = comm.bcast(str(tmp_path_factory.mktemp("demo")) if comm.rank == 0 else None)
    monkeypatch.setenv("CI", "1")
    monkeypatch.setenv("HYDROGEL_DEMO_OUT", os.path.join(out, name))
    runpy.run_path(str(DEMOS / name), run_name="__main__")
    comm.barrier()
    produced = {p.name for p in Path(out, name).rglob("*")}
    assert "run.json" in produced or any(p.endswith(".png") for p in produced)
    assert any(p.endswith(".png") for p in produced)
