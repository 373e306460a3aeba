# # Local pressure in a faceted packing
#
# The osmotic pressure of a packing is the area average of a field that is far from uniform.
# Here one state — 16 particles, $N\Omega = 1/133$, $\varphi \approx 1.73$, fully faceted — is
# analysed element by element: $\Pi_c = -\operatorname{tr}\sigma/2$ per element (positive =
# compressive), its mean $\Pi_k$ over each particle (weighted by current element area), and
# along each facet its mean over the elements touching the middle third of the facet's nodes
# against those touching the outer thirds (next to the junctions). Three trends to look for:
# small particles at higher pressure than large ones, pressure higher mid-facet than at the
# junctions, and particles with fewer facets at higher pressure.
#
# `python demos/local_pressure.py [RUN_DIR | STATE.npz]` (also under `mpiexec -n 2`): without
# an argument the state is compressed once into the output folder and reused afterwards (CI: a
# 4-particle packing at lower φ); a run folder is used through its snapshot at φ, a `.npz`
# state (snapshot or checkpoint) directly, in CI mode too.

# +
# isort: off
import hydrogel_dolfinx  # noqa: F401  (first: loads the DOLFINx wheel, if installed)
# isort: on
import os
import sys
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from hydrogel_dolfinx.analysis.state import analyse_state, pressure_by_facet_count, summary
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.plots.curves import fraction_label
from hydrogel_dolfinx.plots.maps import pressure_map
from hydrogel_dolfinx.protocols.compression import state_at

CI = bool(os.environ.get("CI"))
N_SIDE = 2 if CI else 4  # particles per side
SEED = 2  # seed 1 of the 4 x 4 grid repeats its species layout after two rows
N_OMEGA = 1 / 133
PHI = 1.6 if CI else 1.73  # the first state at or past this φ is analysed
MAX_STEP = 0.05 if CI else 0.01  # compression step in ln L: φ lands within ~2 % past
ROBUST = {"min_step": 1e-5, "saddle_retries": 5}  # hard steps near jamming: cut further
EPS = 1e-4  # strain of the shear step (the pressure does not need it; the facets do)
OUT = Path(os.environ.get("HYDROGEL_DEMO_OUT", "demos/output/local_pressure"))
SOURCE = Path(sys.argv[1]) if len(sys.argv) > 1 else None
# -

# ## The state
#
# A compression from free swelling to φ keeps the first state past φ as a snapshot; an
# existing snapshot in the output folder is used as is.

# +
comm = MPI.COMM_WORLD
t0 = time.perf_counter()
run, snapshot = state_at(PHI, SOURCE, config=PackingConfig(n=N_SIDE, seed=SEED, n_omega=N_OMEGA),
                    out=OUT / "run", comm=comm, max_step=MAX_STEP, **ROBUST)
model = PackingModel.from_run(run, state=snapshot, comm=comm)
t1 = time.perf_counter()
analysis = analyse_state(model, EPS)
numbers = summary(analysis)
t2 = time.perf_counter()
# -

# ## Per particle and per facet

# +
if comm.rank == 0:
    a = analysis
    print(f"N = {a.n_particles}, NΩ = {fraction_label(a.n_omega)}, φ = {numbers['phi']:.4f}, "
          f"Π = {numbers['pressure']:.4f} NkT, {numbers['n_facets']} facets "
          f"({numbers['n_fit']} between two junctions)")
    print(f"{'k':>3} {'species':>7} {'facets':>6} {'Π_k':>8} {'Π_k/Π':>7}")
    for k in np.argsort(a.particle_pressure)[::-1]:
        print(f"{k:3d} {('small', 'large')[a.species[k]]:>7} {a.facet_counts[k]:6d} "
              f"{a.particle_pressure[k]:8.4f} {a.particle_pressure[k] / numbers['pressure']:7.3f}")
    print(f"i)   small {numbers['pressure_small']:.4f} vs large {numbers['pressure_large']:.4f}"
          " NkT (mean Π_k per species)")
    print(f"ii)  mid-facet {numbers['pressure_mid']:.4f} vs junction thirds "
          f"{numbers['pressure_junction']:.4f} NkT: ratio "
          f"{numbers['pressure_mid_over_junction']:.3f}"
          f" (mean of per-facet ratios {numbers['pressure_mid_over_junction_mean']:.3f})")
    groups = ", ".join(f"{m}: {v[0]:.3f} (×{v[2]})"
                       for m, v in pressure_by_facet_count(a).items())
    print(f"iv)  Π_k by facet count {groups}; slope dΠ_k/dn = "
          f"{numbers['pressure_facets_slope']:+.4f} NkT per facet, r = "
          f"{numbers['pressure_facets_r']:+.2f}")
    print(f"check: area average of Π_k = {numbers['pressure_particles']:.12f}, "
          f"network Π = {numbers['pressure']:.12f}")
    figure = pressure_map(a, OUT / "local_pressure.png")
    print(f"wrote {figure}; state {t1 - t0:.1f} s, analysis {t2 - t1:.1f} s")
# -
