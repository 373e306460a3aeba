"""Facet kinematics and local pressure over the snapshots of a set of compression runs.

For every ``snapshots/phi_*.npz`` of the given run folders (e.g. an ensemble's), one
:func:`hydrogel_dolfinx.state_analysis.analyse_state` (shear step ε = 1e-4), and a table of
its :func:`~hydrogel_dolfinx.state_analysis.summary` numbers per state; then the slip and
stretch amplitudes A (ω = A ε sin 2θ) and B (ε_L = B ε cos 2θ, between network vertices)
refitted on the facets pooled per φ and per NΩ, with 95 % confidence intervals. Writes
``OUT/facet_statistics.md`` and ``OUT/facet_statistics.csv``.

    python benchmarks/facet_statistics.py results/ens36/n6_* --phis 1.5,1.9,2.1 \\
        --out benchmarks/output/facet_statistics
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import argparse
import csv
import platform
from pathlib import Path

import numpy as np
from mpi4py import MPI

from hydrogel_dolfinx.analysis.facets import fit_amplitude
from hydrogel_dolfinx.analysis.state import analyse_state, summary
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.plots.curves import fraction_label
from hydrogel_dolfinx.protocols.compression import snapshot_name

COLUMNS = ("n_facets", "n_fit", "slip_A", "slip_A_ci", "strain_B_vertex", "strain_B_vertex_ci",
           "strain_B", "delaunay_mean", "delaunay_std", "pressure_small", "pressure_large",
           "pressure_facets_slope", "pressure_facets_r", "pressure_mid_over_junction")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--phis", default="1.5,1.9,2.1")
    p.add_argument("--eps", type=float, default=1e-4)
    p.add_argument("--out", type=Path, default=Path("benchmarks/output/facet_statistics"))
    a = p.parse_args(argv)
    comm = MPI.COMM_WORLD
    phis = [float(v) for v in a.phis.split(",")]
    rows, pooled, skipped = [], [], []
    for run in a.runs:
        for phi in phis:
            state = run / "snapshots" / f"{snapshot_name(phi)}.npz"
            if not comm.bcast(state.exists(), root=0):
                continue
            if not comm.bcast(_tangent(state) if comm.rank == 0 else None, root=0):
                # the state's own μ routes disagree: a shear step sets off a rearrangement
                # there, and the increment measures that event, not the linear response
                skipped.append(f"{run.name}/{state.name}")
                continue
            model = PackingModel.from_run(run, state=state, comm=comm)
            an = analyse_state(model, a.eps)
            s = summary(an)
            n_omega = model.config.n_omega
            rows.append({"run": run.name, "n_omega": n_omega, "phi_target": phi, **s})
            fit = an.both_junctions
            pooled.append({"n_omega": n_omega, "phi": phi, "theta": an.theta[fit],
                           "omega": an.slip[fit], "eps_L": an.stretch_vertex[fit]})
            if comm.rank == 0:
                print(f"{run.name} φ {s['phi']:.3f}: A = {s['slip_A']:.3f}, "
                      f"B = {s['strain_B_vertex']:.3f}", flush=True)
    if comm.rank == 0 and rows:
        write(a.out, rows, pooled, skipped)
    return 0


def _tangent(state: Path, agree: float = 0.05) -> bool:
    """The snapshot's μ by the two routes agree within ``agree`` (as in the ensemble)."""
    import json

    with np.load(state) as f:
        row = json.loads(str(f["row"]))
    step, lin = float(row.get("mu_step", np.nan)), float(row.get("mu_linear", np.nan))
    return bool(np.isfinite(step) and np.isfinite(lin) and abs(step - lin) <= agree * abs(lin))


def _pool(groups, label) -> str:
    th = np.concatenate([g["theta"] for g in groups])
    A, dA, n = fit_amplitude(th, np.concatenate([g["omega"] for g in groups]), "sin")
    B, dB, _ = fit_amplitude(th, np.concatenate([g["eps_L"] for g in groups]), "cos")
    return f"| {label} | {len(groups)} | {n} | {A:.3f} ± {dA:.3f} | {B:.3f} ± {dB:.3f} |"


def write(out: Path, rows: list[dict], pooled: list[dict], skipped: list[str]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "facet_statistics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    lines = [f"Machine {platform.node()}. Per state: facets (total, between two junctions), "
             "A ± 95 % CI, B (network vertices) ± CI, B between the facet's own end nodes, "
             "Delaunay strain/ε mean and standard deviation, mean pressure of small and large "
             "particles, slope and correlation of particle pressure against its facet count, "
             "mid-facet over near-junction pressure.", "",
             "| run | φ | Π | " + " | ".join(COLUMNS) + " |",
             "|---|---|---|" + "---|" * len(COLUMNS)]
    for r in rows:
        cells = " | ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c])
                           for c in COLUMNS)
        lines.append(f"| {r['run']} | {r['phi']:.3f} | {r['pressure']:.3f} | {cells} |")
    lines += ["", "Pooled fits:", "", "| group | states | facets | A | B (vertices) |",
              "|---|---|---|---|---|"]
    for phi in sorted({g["phi"] for g in pooled}):
        lines.append(_pool([g for g in pooled if g["phi"] == phi], f"φ ≈ {phi:g}"))
    for n_omega in sorted({g["n_omega"] for g in pooled}, reverse=True):
        lines.append(_pool([g for g in pooled if g["n_omega"] == n_omega],
                           f"NΩ = {fraction_label(n_omega)}"))
    lines.append(_pool(pooled, "all"))
    keys = ("delaunay_mean", "delaunay_std", "pressure_small", "pressure_large",
            "pressure_mid_over_junction", "pressure_facets_slope")
    ratio = np.nanmean([r["pressure_small"] / r["pressure_large"] for r in rows])
    lines += ["", "Means over the states: " + ", ".join(
        f"{k} {np.nanmean([r[k] for r in rows]):.4g}" for k in keys)
        + f"; small/large pressure ratio {ratio:.4f}."]
    if skipped:
        lines += ["", "Left out (μ routes disagree by more than 5 %: not a linear-response "
                  "state): " + ", ".join(skipped) + "."]
    (out / "facet_statistics.md").write_text("\n".join(lines) + "\n")
    print(out / "facet_statistics.md")


if __name__ == "__main__":
    raise SystemExit(main())
