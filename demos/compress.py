# # Compressing a hydrogel packing
#
# A periodic square cell holds $N = n^2$ Flory–Rehner disks, a 50:50 mixture of dry radii 1
# and 1.4 assigned at random to the sites of a square grid. The disks start freely swollen,
# $J = J_0$, with clearance. Up to jamming they carry no load and are compressed as rigid
# disks; from there every step maps all nodes and the cell affinely, $x \to s x$, and
# re-equilibrates the finite-element energy
#
# $$ E(u) = \sum_k \int_{\Omega_k} W(F)\,dX + \sum_{\text{node pairs}} \phi(r_{ij}), $$
#
# with PETSc SNES. After every accepted state the network stress gives the osmotic pressure
# $\Pi = -\mathrm{tr}\,\bar\sigma/2$ and the volume fraction $\phi = J_0 A_\text{dry}/A_\text{gel}$,
# which we compare with the monolith $\Pi(J_0/\phi)$ (Cauchy forms throughout).
#
# Run it with `python demos/compress.py` or `mpiexec -n 2 python demos/compress.py`.

# +
# isort: off
import hydrogel_dolfinx  # noqa: F401  (first: loads the DOLFINx wheel, if installed)
# isort: on
import os

from mpi4py import MPI

from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

# Parameters: 16 particles, NΩ = 1/133, up to Π ≈ 4 NkT (CI: 4 particles to Π ≈ 1)
N_SIDE = 2 if os.environ.get("CI") else 4  # particles per side (CI: 4 particles)
SEED = 1
N_OMEGA = 1 / 133
TARGET_PRESSURE = 1.0 if os.environ.get("CI") else 4.0
# the coarse mesh (R = 0.6 = 6h) keeps the demo short: φ at equal Π agrees with the default
# mesh (h = 0.07) to 0.003 %, but μ does not (8 % high), so drop it for moduli
SURFACE_SPACING = 0.1
OUT = os.environ.get("HYDROGEL_DEMO_OUT", "results/demo_compress")
# -

# The output directory keeps `compression.csv`, `run.json` and a checkpoint; running the demo
# again continues (or simply re-reports) the saved run instead of overwriting it.

# +
config = PackingConfig(n=N_SIDE, seed=SEED, n_omega=N_OMEGA, surface_spacing=SURFACE_SPACING)
control = CompressionControl(target_pressure=TARGET_PRESSURE)
comm = MPI.COMM_WORLD
# rank 0 decides: a saved run in OUT is continued (or re-reported) rather than overwritten
resume = comm.bcast(os.path.exists(os.path.join(OUT, "run.json")), root=0)
rows = compress(config, control, OUT, resume=resume, comm=comm, progress=True)
# -

# ## Π(φ) against the monolith
#
# Below jamming both vanish. Above it, the packing's pressure follows the monolith within a
# few per cent: the local $J$ varies, but $\Pi(J)$ is nearly linear over that spread.

# +
if comm.rank == 0:
    print(f"\nN = {N_SIDE**2}, NΩ = 1/{1 / N_OMEGA:.0f}, J0 = {config.j0:.6g}")
    print(f"{'φ':>8} {'Π':>9} {'Π monolith':>11} {'rel. diff':>10} {'contacts':>9} {'SNES':>5}")
    for r in rows:
        mono = r["pressure_monolith"]
        rel = f"{r['pressure'] / mono - 1:+.2%}" if mono > 0.05 else "—"
        print(f"{r['phi']:8.4f} {r['pressure']:9.4f} {mono:11.4f} {rel:>10} "
              f"{r['n_contacts']:9d} {r['snes_iterations']:5d}")
    from hydrogel_dolfinx.plots.curves import pressure_phi_figure

    figure = pressure_phi_figure(
        os.path.join(OUT, "pressure_phi.png"),
        [{"n_omega": N_OMEGA, "phi": [r["phi"] for r in rows],
          "pressure": [r["pressure"] for r in rows], "label": f"N = {N_SIDE**2}"}],
    )
    print(f"wrote {figure} and {os.path.join(OUT, 'compression.csv')}")
# -
