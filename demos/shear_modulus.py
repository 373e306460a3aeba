# # Shear modulus of a compressed packing, μ(Π)
#
# At every jammed state of a compression the tangent shear modulus is measured by the
# axial step $x \to (1+\varepsilon)x,\ y \to (1-\varepsilon)y$ of all nodes and the cell,
# re-equilibrated, $\mu = \Delta\sigma_s / 2\varepsilon$ with
# $\sigma_s = (\bar\sigma_{xx} - \bar\sigma_{yy})/2$, and by linear response (one solve with
# the equilibrium Hessian). The monolith has $\mu = NkT$ at every pressure; the packing
# starts from zero at jamming and stays below it, because facets slip.
#
# This is a reduced ensemble that runs in minutes (`mpiexec -n 2 python demos/shear_modulus.py`
# works too); `hydrogel-dolfinx ensemble` runs the full one.

# +
# isort: off
import hydrogel_dolfinx  # noqa: F401  (first: loads the DOLFINx wheel, if installed)
# isort: on
import os
from pathlib import Path

import numpy as np
from mpi4py import MPI

from hydrogel_dolfinx.analysis.statistics import bin_by_pressure, load_run, write_binned
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.plots.curves import shear_modulus_figure
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

CI = bool(os.environ.get("CI"))
N_SIDE = 2  # 4 particles per run
SEEDS = (1,) if CI else (1, 2)
N_OMEGAS = (1 / 20,) if CI else (1 / 20, 1 / 133)
TARGET_PRESSURE = 2.0 if CI else 4.0
MESH = {"surface_spacing": 0.1} if CI else {}  # CI: the coarse mesh (the default is h = 0.07)
BIN_WIDTH = 0.5
OUT = Path(os.environ.get("HYDROGEL_DEMO_OUT", "results/demo_shear_modulus"))
# -

# Each run keeps its own directory (resumable); μ by both routes is in its table.

# +
comm = MPI.COMM_WORLD
paths = []
for n_omega in N_OMEGAS:
    for seed in SEEDS:
        path = OUT / f"nomega{1 / n_omega:.0f}_seed{seed}"
        config = PackingConfig(n=N_SIDE, seed=seed, n_omega=n_omega, **MESH)
        resume = comm.bcast((path / "run.json").exists(), root=0)
        compress(config, CompressionControl(target_pressure=TARGET_PRESSURE), path,
                 resume=resume, comm=comm, progress=False)
        paths.append(path)
# -

# ## Binned in Π, and the two routes side by side

# +
if comm.rank == 0:
    runs = [load_run(p) for p in paths]
    edges = np.arange(0.0, TARGET_PRESSURE + BIN_WIDTH, BIN_WIDTH)
    binned = bin_by_pressure(runs, edges)
    write_binned(OUT / "ensemble.csv", binned)
    figure = shear_modulus_figure(
        OUT / "shear_modulus.png", binned,
        [{"n_omega": r["config"]["n_omega"], "phi": r["columns"]["phi"],
          "pressure": r["columns"]["pressure"]} for r in runs])
    print(f"{'NΩ':>7} {'Π':>7} {'μ step':>8} {'μ linear':>9} {'rel. diff':>10}")
    for r in runs:
        c = r["columns"]
        for P, a, b in zip(c["pressure"], c["mu_step"], c["mu_linear"], strict=True):
            if np.isfinite(a):
                print(f"{r['config']['n_omega']:7.4f} {P:7.3f} {a:8.4f} {b:9.4f} "
                      f"{a / b - 1:+10.1e}")
    print(f"wrote {figure}")
# -
