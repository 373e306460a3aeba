# # Facet slip and stretch against facet angle
#
# If the facet network followed the imposed shear $E = \varepsilon\,\mathrm{diag}(1, -1)$
# affinely, a facet of tangent $t$ at angle $\theta$ and normal $n$ would slip by
# $\omega = t\cdot E n = \varepsilon \sin 2\theta$ and stretch by
# $\varepsilon_L = t\cdot E t = \varepsilon \cos 2\theta$. This collects $\omega/\varepsilon$ and
# $\varepsilon_L/\varepsilon$ of every facet between two junctions, for the three
# cross-link densities at $\varphi \approx 1.5, 1.9, 2.1$, and fits the amplitudes
# $A$ (of $\sin 2\theta$) and $B$ (of $\cos 2\theta$). The stretch is measured between the
# end nodes of each facet's two sides and, in a second figure, between the network vertices
# (each the mean of the ends of the facets meeting at a junction).
#
# `python demos/facet_angles.py [RUN_DIR ...]` (also under `mpiexec -n 2`). With run folders
# (or their `snapshots` folders), e.g. `results/ens36/*`, their snapshots at these φ are
# used (in CI mode too). Without, 16-particle packings are compressed into the output folder,
# once; CI mode takes one NΩ, 4 particles and two φ.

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

from hydrogel_dolfinx.analysis.facets import fit_amplitude
from hydrogel_dolfinx.analysis.state import analyse_state, summary
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.plots.curves import fraction_label
from hydrogel_dolfinx.plots.maps import facet_angle_figure
from hydrogel_dolfinx.protocols.compression import run_and_state, snapshots_at

CI = bool(os.environ.get("CI"))
N_SIDE = 2 if CI else 4
SEED = 2  # seed 1 of the 4 x 4 grid repeats its species layout after two rows
N_OMEGAS = (1 / 20,) if CI else (1 / 20, 1 / 133, 1 / 754)
PHIS = (1.5, 1.9) if CI else (1.5, 1.9, 2.1)
MAX_STEP = 0.05 if CI else 0.01  # compression step in ln L: φ lands within ~2 % past
ROBUST = {"min_step": 1e-5, "saddle_retries": 5}  # hard steps near jamming: cut further
EPS = 1e-4
OUT = Path(os.environ.get("HYDROGEL_DEMO_OUT", "demos/output/facet_angles"))
SOURCES = [Path(p) for p in sys.argv[1:]]
# -

# ## The states
#
# Each run keeps the first state past every φ of `PHIS` as a snapshot.

# +
comm = MPI.COMM_WORLD
t0 = time.perf_counter()
runs = [p.parent if p.name == "snapshots" else p for p in SOURCES]
if not runs:
    for n_omega in N_OMEGAS:
        run = OUT / f"n{N_SIDE}_nomega{1 / n_omega:.0f}_seed{SEED}"
        config = PackingConfig(n=N_SIDE, seed=SEED, n_omega=n_omega)
        snapshots_at(config, PHIS, run, comm=comm, max_step=MAX_STEP, **ROBUST)
        runs.append(run)
states = [(run, phi, run_and_state(run, phi)[1]) for run in runs for phi in PHIS]
present = comm.bcast([s[2].exists() for s in states], root=0)
missing = [s[2] for s, ok in zip(states, present, strict=True) if not ok]
states = [s for s, ok in zip(states, present, strict=True) if ok]
t1 = time.perf_counter()
# -

# ## One shear step per state

# +
groups, rows = [], []
for run, phi, path in states:
    model = PackingModel.from_run(run, state=path, comm=comm)
    a = analyse_state(model, EPS)
    fit = a.both_junctions
    groups.append({"n_omega": a.n_omega, "phi": phi, "theta": a.theta[fit],
                   "omega": a.slip[fit], "eps_L": a.stretch[fit],
                   "eps_L_vertex": a.stretch_vertex[fit]})
    rows.append((run.name, summary(a)))
t2 = time.perf_counter()
# -

# ## Amplitudes
#
# Per state, per NΩ (all φ) and over everything: $A = 1$, $B = 1$ is the affine network.

# +
if comm.rank == 0:
    for p in missing:
        print(f"no snapshot {p}: skipped")
    print(f"{'run':>24} {'φ':>6} {'Π':>6} {'facets':>6} {'A':>13} {'B':>13} {'B vertex':>13} "
          f"{'Del. std':>8}")
    for name, s in rows:
        print(f"{name:>24} {s['phi']:6.3f} {s['pressure']:6.2f} {s['n_fit']:6d} "
              f"{s['slip_A']:7.3f}±{s['slip_A_ci']:.3f} {s['strain_B']:7.3f}±"
              f"{s['strain_B_ci']:.3f} {s['strain_B_vertex']:7.3f}±"
              f"{s['strain_B_vertex_ci']:.3f} {s['delaunay_std']:8.4f}")

    def pooled(sel, label):
        if not sel:
            return
        th = np.concatenate([g["theta"] for g in sel])
        A, dA, n = fit_amplitude(th, np.concatenate([g["omega"] for g in sel]), "sin")
        B, dB, _ = fit_amplitude(th, np.concatenate([g["eps_L"] for g in sel]), "cos")
        Bv, dBv, _ = fit_amplitude(th, np.concatenate([g["eps_L_vertex"] for g in sel]), "cos")
        print(f"{label:>24}: {n:4d} facets, A = {A:.3f} ± {dA:.3f}, B = {B:.3f} ± {dB:.3f}, "
              f"B vertex = {Bv:.3f} ± {dBv:.3f}")

    for n_omega in sorted({g["n_omega"] for g in groups}, reverse=True):
        pooled([g for g in groups if g["n_omega"] == n_omega],
               f"NΩ = {fraction_label(n_omega)}")
    pooled(groups, "all")
    if groups:
        # ε_L as the model defines it: between the vertices of the facet network
        figure = facet_angle_figure([g | {"eps_L": g["eps_L_vertex"]} for g in groups],
                                    OUT / "facet_angles.png")
        ends = facet_angle_figure(groups, OUT / "facet_angles_ends.png")
        print(f"wrote {figure} (ε_L between network vertices), {ends} (between the facet's "
              "own end nodes)")
    print(f"states {t1 - t0:.1f} s, analyses {t2 - t1:.1f} s")
# -
