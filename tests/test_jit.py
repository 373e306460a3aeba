"""Processes that compile the same form at once all get it (FFCx's default 10 s wait for a
compile running elsewhere is too short when ensemble groups or test workers start alike)."""

import os
import subprocess
import sys
import time

import pytest
from mpi4py import MPI

CHILD = """
import sys, time
from pathlib import Path
import hydrogel_dolfinx
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI
from hydrogel_dolfinx import jit
m = mesh.create_unit_square(MPI.COMM_SELF, 2, 2)
u = fem.Function(fem.functionspace(m, ("Lagrange", 2)))
energy = (ufl.exp(u) * ufl.inner(ufl.grad(u), ufl.grad(u)) + ufl.ln(2 + u**2)) * ufl.dx
start = Path(sys.argv[1])
Path(sys.argv[2]).touch()
while not start.exists():  # both ask for the form within milliseconds of each other
    time.sleep(0.001)
jit.form(ufl.derivative(ufl.derivative(energy, u), u))
"""


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns serial subprocesses")
def test_two_processes_compiling_one_form_both_get_it(tmp_path):
    # a user option of no wait at all: with DOLFINx's own wait the second process raises
    # TimeoutError while the first compiles (checked by hand); the package's wait covers it
    (tmp_path / "dolfinx_jit_options.json").write_text('{"timeout": 0}')
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"),
           "XDG_CONFIG_HOME": str(tmp_path / "config")}
    start, ready = tmp_path / "start", [tmp_path / f"ready{i}" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, str(start), str(r)], cwd=tmp_path,
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for r in ready]
    deadline = time.time() + 300
    while not all(r.exists() for r in ready):
        assert all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        assert time.time() < deadline
        time.sleep(0.01)
    start.touch()
    results = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err[-400:] for _, err in results]
