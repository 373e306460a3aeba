# # A homogeneous block against the exact monolith
#
# A single Flory–Rehner gel held at the affine boundary displacement
# $x = F_b X$, $F_b = \lambda\,\mathrm{diag}(1+\varepsilon, 1-\varepsilon)$,
# $\lambda = \sqrt{J_0/\varphi}$, has the affine map as its exact equilibrium. Its mean Cauchy
# stress must therefore match the monolith formulas of `hydrogel_dolfinx.monolith`
#
# $$ s(J) = (1 - 1/J) + \frac{1}{N\Omega}\left[\ln(1 - 1/J) + 1/J\right], \qquad
#    \Pi = -s, \qquad K = J\,\frac{ds}{dJ}, \qquad \mu = 1, $$
#
# up to the solver tolerance, on any (distorted) mesh. The block does not use these formulas,
# so this checks energy, residual, Jacobian, Newton solver and measurement at once.
#
# * $\Pi$ is read from the FE stress, $\Pi = -\operatorname{tr}\bar\sigma/2$.
# * $K$ is a central difference of the FE mean stress $s = -\Pi$ in $\varphi$, relative step
#   $h$: $K \approx J\,[s(\varphi(1-h)) - s(\varphi(1+h))]/[J_- - J_+]$ with the measured
#   mean $J$ of each state.
# * $\mu$ follows from one axial shear step: $\mu = \Delta\sigma_s/(2\varepsilon)$,
#   $\sigma_s = (\bar\sigma_{xx} - \bar\sigma_{yy})/2$. For this law
#   $\Delta\sigma_s/(2\varepsilon) = 1/(1-\varepsilon^2)$ exactly, so the step error is
#   $\varepsilon^2$.
#
# Numbers are computed collectively, so the demo runs unchanged under `mpiexec -n 2`; the table
# is printed with 13 significant digits so serial and parallel output can be compared by `diff`.

# +
# isort: off
import hydrogel_dolfinx  # noqa: F401  (first: loads the DOLFINx wheel, if installed)
# isort: on
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from mpi4py import MPI

from hydrogel_dolfinx.block import solve_block
from hydrogel_dolfinx.monolith import (
    compression_modulus,
    free_swelling_ratio,
    osmotic_pressure,
    shear_modulus,
)

# -

# ## Parameters

# +
N_OMEGA = 1 / 20  # cross-links per solvent volume in the dry state
CHI = 0.0  # Flory χ (0 as in the paper)
PHIS = (1.2, 1.8, 2.5)  # volume fractions φ = J0/J (φ = 1 would make Π's relative error 0/0)
PHI_STEP = 1e-4  # relative step in φ for the central difference giving K
SHEAR = 1e-4  # axial shear ε for μ
MESH_N = 6  # n × n × 4 crossed triangles of the distorted unit square
OUTPUT = Path(__file__).resolve().parent / "output" / "monolith_block.csv"
if os.environ.get("CI"):
    PHIS = PHIS[1:2]  # one state keeps CI short
# -

# ## Solves
#
# Four equilibria per φ: the state itself, φ(1 ± h) for $K$, and the sheared state for $\mu$.

# +
QUANTITIES = ("Pi", "K", "mu")


def block_moduli(phi: float, comm: MPI.Comm) -> dict[str, float]:
    """FE and exact Π, K, μ of the block at volume fraction φ."""

    def state(phi_: float, shear: float = 0.0):
        return solve_block(N_OMEGA, phi_, chi=CHI, shear=shear, n=MESH_N, comm=comm)[0]

    base = state(phi)
    plus, minus = state(phi * (1 + PHI_STEP)), state(phi * (1 - PHI_STEP))
    sheared = state(phi, SHEAR)
    J = base.mean_J
    # s = −Π; a larger φ is a smaller J, hence (s₋ − s₊)/(J₋ − J₊) with ₋ = φ(1 − h)
    k_fe = J * (plus.pressure - minus.pressure) / (minus.mean_J - plus.mean_J)
    values = {
        "phi": phi,
        "J": J,
        "Pi_fe": base.pressure,
        "Pi_exact": float(osmotic_pressure(J, N_OMEGA, CHI)),
        "K_fe": k_fe,
        "K_exact": float(compression_modulus(J, N_OMEGA, CHI)),
        "mu_fe": (sheared.shear_stress - base.shear_stress) / (2 * SHEAR),
        "mu_exact": float(shear_modulus(J)),
    }
    for q in QUANTITIES:
        values[f"{q}_rel_error"] = abs(values[f"{q}_fe"] / values[f"{q}_exact"] - 1.0)
    return values


# -

# ## Table


# +
def main(
    phis: Sequence[float] | None = None,
    *,
    comm: MPI.Comm = MPI.COMM_WORLD,
    output: Path | None = OUTPUT,
) -> dict[str, np.ndarray]:
    """Run every φ; print and (rank 0) write the table; return its columns on every rank."""
    rows = [block_moduli(phi, comm) for phi in (PHIS if phis is None else phis)]
    results = {key: np.array([row[key] for row in rows]) for key in rows[0]}
    if comm.rank == 0:
        # no rank count here: the output of any number of ranks should `diff` clean
        print(f"NΩ = {N_OMEGA:.6g}, χ = {CHI:g}, J0 = {free_swelling_ratio(N_OMEGA, CHI):.6g}")
        print(f"{'phi':>6} {'qty':>3} {'FE':>19} {'exact':>19} {'rel. error':>19}")
        for row in rows:
            for q in QUANTITIES:
                print(f"{row['phi']:6.3f} {q:>3} {row[f'{q}_fe']:19.12e} "
                      f"{row[f'{q}_exact']:19.12e} {row[f'{q}_rel_error']:19.12e}")
        if output is not None:
            output.parent.mkdir(parents=True, exist_ok=True)
            np.savetxt(output, np.column_stack(list(results.values())), delimiter=",",
                       fmt="%.12e", header=",".join(results), comments="")
            print(f"wrote {output}")
    return results


if __name__ == "__main__":
    main()
# -
