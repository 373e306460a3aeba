# # Facet slip and local shear strain under a small shear step
#
# A packing of 36 particles, $N\Omega = 1/20$, at $\varphi \approx 2.1$ takes one axial shear
# step $x \to (1+\varepsilon)x,\ y \to (1-\varepsilon)y$ and re-equilibrates. Inside the
# particles the local shear strain
# $\gamma = (\partial_x\delta u_x - \partial_y\delta u_y)/2\varepsilon$ is about 1 in the
# particle centres but not near facets and junctions. Facets along the diagonals slip, facets
# along the axes do not slip but shorten (vertical) or lengthen (horizontal): the facet network
# deforms nearly affinely, $\omega/\varepsilon \approx \sin 2\theta$,
# $\varepsilon_L/\varepsilon \approx \cos 2\theta$. The close-up is the facet closest to
# vertical whose two ends are triple junctions (T upper, B lower). The centroids, triangulated
# (periodic Delaunay), strain almost homogeneously.
#
# `python demos/facet_slip.py [RUN_DIR | STATE.npz]` (also under `mpiexec -n 2`): without an
# argument the state is compressed into the output folder (once; CI: 4 particles); a run
# folder of the ensemble (`results/ens36/n6_nomega1_20_seed1`) is used through its snapshot
# at φ, a `.npz` state (snapshot or checkpoint) directly, in CI mode too.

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

from hydrogel_dolfinx.analysis.state import analyse_state, summary
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.plots.maps import shear_map, slip_map, vertical_facet
from hydrogel_dolfinx.protocols.compression import state_at

CI = bool(os.environ.get("CI"))
N_SIDE = 2 if CI else 6
SEED = 1
N_OMEGA = 1 / 20
PHI = 1.9 if CI else 2.1
MAX_STEP = 0.05 if CI else 0.01  # compression step in ln L: φ lands within ~2 % past
ROBUST = {"min_step": 1e-5, "saddle_retries": 5}  # hard steps near jamming: cut further
EPS = 1e-4
OUT = Path(os.environ.get("HYDROGEL_DEMO_OUT", "demos/output/facet_slip"))
SOURCE = Path(sys.argv[1]) if len(sys.argv) > 1 else None
# -

# ## The state

# +
comm = MPI.COMM_WORLD
t0 = time.perf_counter()
run, state = state_at(PHI, SOURCE, config=PackingConfig(n=N_SIDE, seed=SEED, n_omega=N_OMEGA),
                    out=OUT / "run", comm=comm, max_step=MAX_STEP, **ROBUST)
model = PackingModel.from_run(run, state=state, comm=comm)
t1 = time.perf_counter()
analysis = analyse_state(model, EPS)
numbers = summary(analysis)
t2 = time.perf_counter()
# -

# ## Numbers and figures
#
# The fits use the facets whose two ends are junctions. The stretch is given twice: between
# the end nodes of the facet's two sides, and between the network vertices, each the mean of
# the ends of the three facets meeting there (this one sees the third particle at a junction
# advance into the facet or retreat from it). The Delaunay strain's area-weighted
# mean is 1 by construction (the triangles tile the cell), so its plain mean and spread are
# what carries information.

# +
if comm.rank == 0:
    a = analysis
    print(f"{state}: N = {a.n_particles}, φ = {numbers['phi']:.4f}, "
          f"Π = {numbers['pressure']:.4f} NkT, ε = {EPS:g} ({a.shear_iterations} SNES its)")
    print(f"facets {numbers['n_facets']}, between two junctions {numbers['n_fit']}")
    print(f"slip     ω/ε   = A sin 2θ: A = {numbers['slip_A']:.3f} ± {numbers['slip_A_ci']:.3f}")
    print(f"stretch  ε_L/ε = B cos 2θ: B = {numbers['strain_B']:.3f} ± "
          f"{numbers['strain_B_ci']:.3f} (facet end nodes), {numbers['strain_B_vertex']:.3f} ± "
          f"{numbers['strain_B_vertex_ci']:.3f} (junction vertices)")
    print(f"Delaunay strain/ε: mean {numbers['delaunay_mean']:.4f}, std "
          f"{numbers['delaunay_std']:.4f}, range [{numbers['delaunay_min']:.3f}, "
          f"{numbers['delaunay_max']:.3f}] (area-weighted mean "
          f"{numbers['delaunay_mean_area']:.6f})")
    print(f"local shear strain γ: area mean {numbers['shear_strain_mean']:.3f}, std "
          f"{numbers['shear_strain_std']:.3f}")
    f = vertical_facet(a)
    if f is not None:
        fac = a.facets[f]
        print(f"close-up: facet {fac.particles}, θ = {np.degrees(fac.theta):.1f}°, "
              f"ω/ε = {a.slip[f]:+.3f}, ε_L/ε = {a.stretch[f]:+.3f} (vertices "
              f"{a.stretch_vertex[f]:+.3f}), third particles at the ends {fac.others[0]} and "
              f"{fac.others[1]}")
    paths = [shear_map(a, OUT / "shear_strain.png", closeup=f),
             slip_map(a, OUT / "facet_slip.png")]
    print("wrote " + ", ".join(str(p) for p in paths))
    print(f"state {t1 - t0:.1f} s, analysis {t2 - t1:.1f} s, figures "
          f"{time.perf_counter() - t2:.1f} s")
# -
