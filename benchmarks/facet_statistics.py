"""Facet kinematics and local pressure over the snapshots of a set of compression runs.

For every ``snapshots/phi_*.npz`` of the given run folders (e.g. an ensemble's), one
:func:`hydrogel_dolfinx.analysis.state.analyse_state` (shear step ε = 1e-4), and a table of
its :func:`~hydrogel_dolfinx.analysis.state.summary` numbers per state; then the slip and
stretch amplitudes A (ω = A ε sin 2θ) and B (ε_L = B ε cos 2θ, between network vertices)
refitted on the facets pooled per φ and per NΩ, with 95 % confidence intervals.

The runs are those of ``ensemble_statistics.py`` (its ``runs`` folder, snapshots at φ = 1.5,
1.9, 2.1) unless given. Raw results: ``benchmarks/data/facet_statistics.json`` (per state the
summary numbers and, for the pooled fits, each fitted facet's θ, ω and ε_L); the report
``benchmarks/output/facet_statistics/facet_statistics.md`` is made from it alone.

    python benchmarks/facet_statistics.py [RUN ...] [--phis 1.5,1.9,2.1]   # mpiexec works
    python benchmarks/facet_statistics.py --report-only
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np

NAME = "facet_statistics"
OUT = harness.OUTPUT / NAME
ENSEMBLE = harness.OUTPUT / "ensemble_statistics" / "runs"

COLUMNS = ("n_facets", "n_fit", "slip_A", "slip_A_ci", "strain_B_vertex", "strain_B_vertex_ci",
           "strain_B", "delaunay_mean", "delaunay_std", "pressure_small", "pressure_large",
           "pressure_facets_slope", "pressure_facets_r", "pressure_mid_over_junction")


def _tangent(state: Path) -> bool:
    """The snapshot's μ by the two routes agree (the ensemble's rule, harness.tangent)."""
    import json

    with np.load(state) as f:
        row = json.loads(str(f["row"]))
    return harness.is_tangent({"mu_linear": row.get("mu_linear"), "mu_step": row.get("mu_step")})


def _analyse(run: Path, state: Path, phi: float, eps: float, comm) -> dict:
    from hydrogel_dolfinx.analysis.state import analyse_state, summary
    from hydrogel_dolfinx.model import PackingModel

    model = PackingModel.from_run(run, state=state, comm=comm)
    an = analyse_state(model, eps)
    fit = an.both_junctions
    return {"run": run.name, "n_omega": model.config.n_omega, "phi_target": phi,
            **summary(an), "theta": an.theta[fit], "omega": an.slip[fit],
            "eps_L": an.stretch_vertex[fit]}


def run(args) -> None:
    from mpi4py import MPI

    from hydrogel_dolfinx.protocols.compression import snapshot_name

    comm = MPI.COMM_WORLD
    runs = args.runs or sorted(p.parent for p in ENSEMBLE.glob("*/run.json"))
    if not runs:
        raise harness.HarnessError(f"no runs in {harness.relative(ENSEMBLE)}: run "
                                   "`python benchmarks/ensemble_statistics.py` first")
    phis = [float(v) for v in args.phis.split(",")]
    states, skipped = [], []
    for path in runs:
        for phi in phis:
            state = path / "snapshots" / f"{snapshot_name(phi)}.npz"
            if not comm.bcast(state.exists(), root=0):
                continue
            if not comm.bcast(_tangent(state) if comm.rank == 0 else None, root=0):
                # the state's own μ routes disagree: a shear step sets off a rearrangement
                # there, and the increment measures that event, not the linear response
                skipped.append(f"{path.name}/{state.name}")
                continue
            states.append(_analyse(path, state, phi, args.eps, comm))
            if comm.rank == 0:
                s = states[-1]
                print(f"{path.name} φ {s['phi']:.3f}: A = {s['slip_A']:.3f}, "
                      f"B = {s['strain_B_vertex']:.3f}", flush=True)
    if not states:
        raise harness.HarnessError("no tangent snapshot at φ = " + args.phis)
    if comm.rank == 0:
        harness.write_data(NAME, {"eps": args.eps, "phis": phis, "states": states,
                                  "skipped": skipped})
    if comm.rank:  # the report is rank 0's
        raise SystemExit(0)


def _pool(groups, label) -> list:
    from hydrogel_dolfinx.analysis.facets import fit_amplitude

    th = np.concatenate([np.asarray(g["theta"], float) for g in groups])
    A, dA, n = fit_amplitude(th, np.concatenate([np.asarray(g["omega"], float)
                                                 for g in groups]), "sin")
    B, dB, _ = fit_amplitude(th, np.concatenate([np.asarray(g["eps_L"], float)
                                                 for g in groups]), "cos")
    return [label, len(groups), n, f"{A:.3f} ± {dA:.3f}", f"{B:.3f} ± {dB:.3f}"]


def report(args) -> list:
    from hydrogel_dolfinx.plots.curves import fraction_label

    data = harness.read_data(NAME)
    rows = data["states"]
    cells = [[r["run"], f"{r['phi']:.3f}", f"{r['pressure']:.3f}",
              *(f"{harness.num(r[c]):.4g}" if isinstance(r[c], float) or r[c] is None
                else str(r[c]) for c in COLUMNS)] for r in rows]
    pooled = [_pool([r for r in rows if r["phi_target"] == phi], f"φ ≈ {phi:g}")
              for phi in sorted({r["phi_target"] for r in rows})]
    pooled += [_pool([r for r in rows if r["n_omega"] == m], f"NΩ = {fraction_label(m)}")
               for m in sorted({r["n_omega"] for r in rows}, reverse=True)]
    pooled.append(_pool(rows, "all"))
    keys = ("delaunay_mean", "delaunay_std", "pressure_small", "pressure_large",
            "pressure_mid_over_junction", "pressure_facets_slope")
    ratio = np.nanmean([harness.num(r["pressure_small"]) / harness.num(r["pressure_large"])
                        for r in rows])
    lines = [f"Machine {data['machine']['node']}. Per state: facets (total, between two "
             "junctions), A ± 95 % CI, B (network vertices) ± CI, B between the facet's own end "
             "nodes, Delaunay strain/ε mean and standard deviation, mean pressure of small and "
             "large particles, slope and correlation of particle pressure against its facet "
             "count, mid-facet over near-junction pressure.", "",
             *harness.table(["run", "φ", "Π", *COLUMNS], cells), "", "Pooled fits:", "",
             *harness.table(["group", "states", "facets", "A", "B (vertices)"], pooled), "",
             "Means over the states: " + ", ".join(
                 f"{k} {np.nanmean([harness.num(r[k]) for r in rows]):.4g}" for k in keys)
             + f"; small/large pressure ratio {ratio:.4f}."]
    if data["skipped"]:
        lines += ["", "Left out (μ routes disagree by more than 5 %: not a linear-response "
                  "state): " + ", ".join(data["skipped"]) + "."]
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force)]


def options(p) -> None:
    p.add_argument("runs", nargs="*", type=Path, help="run folders (default: the ensemble's)")
    p.add_argument("--phis", default="1.5,1.9,2.1")
    p.add_argument("--eps", type=float, default=1e-4)


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
