"""One packing under two contact models, side by side: the element pressure of each run's
snapshot at the same φ, on one colour scale, each titled with the empty share of the cell,
and the facet readings of each (slip A, facet strain B, Delaunay spread) in a CSV beside it.

    python benchmarks/contact_maps.py \\
        benchmarks/output/ensemble_statistics/runs/n6_nomega1_20_seed5 \\
        benchmarks/output/ensemble_barrier/runs/n6_nomega1_20_seed5 \\
        --phi 2.1 --out docs/contact_maps_N36.png

The runs are folders of the ensemble command with the same seed, NΩ and mesh (the tool
refuses others: the packings would differ). Each snapshot is the first state past φ, so the
two φ differ by up to one compression step; the analysis takes one shear step ε = 1e-4 per
state (seconds). A tool over run folders (not committed), not a registered benchmark.
"""

from __future__ import annotations

# isort: off
import hydrogel_dolfinx  # noqa: F401  (first: loads the DOLFINx wheel, if installed)
# isort: on
import argparse
import csv
import json
from pathlib import Path

from hydrogel_dolfinx.analysis.state import analyse_state, summary
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.plots.maps import pressure_maps
from hydrogel_dolfinx.protocols.compression import snapshot_name

SAME = ("n", "seed", "n_omega", "ratio", "surface_spacing", "degree")  # the packing and mesh
LABELS = {"node-pair": "node pairs (the paper's law)", "barrier": "point–edge barrier",
          "smooth-barrier": "smooth barrier"}
COLUMNS = ("run", "contact", "barrier_width", "phi", "pressure", "skin_fraction", "slip_A",
           "slip_A_ci", "strain_B", "strain_B_ci", "strain_B_vertex", "delaunay_std",
           "n_facets", "n_fit")


def config_of(run: Path) -> dict:
    return json.loads((run / "run.json").read_text())["parameters"]["config"]


def check_same_packing(runs: list[Path]) -> None:
    """Refuse runs of different packings or meshes, naming the parameter that differs."""
    first = config_of(runs[0])
    for run in runs[1:]:
        other = config_of(run)
        for key in SAME:
            if other.get(key) != first.get(key):
                raise SystemExit(f"{run}: {key} = {other.get(key)!r}, but {runs[0]} has "
                                 f"{first.get(key)!r}; the maps compare one packing")


def snapshot(run: Path, phi: float) -> Path:
    state = run / "snapshots" / f"{snapshot_name(phi)}.npz"
    if not state.exists():
        raise SystemExit(f"{run}: no snapshot at φ = {phi} ({state.name}); the run has "
                         f"not got that far, or saved other snapshots")
    return state


def row(run: Path, state: Path) -> tuple[dict, object]:
    cfg = config_of(run)
    model = PackingModel.from_run(run, state=state)
    analysis = analyse_state(model, 1e-4)
    s = summary(analysis) | {"skin_fraction": analysis.measurement["skin_fraction"]}
    out = {"run": str(run), "contact": cfg["contact"],
           "barrier_width": cfg["barrier_width"] if "barrier" in cfg["contact"] else ""}
    out |= {k: s[k] for k in COLUMNS if k in s}
    model.close()
    return out, analysis


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--phi", type=float, default=2.1, help="snapshot φ (default 2.1)")
    p.add_argument("--out", type=Path, default=Path("docs/contact_maps_N36.png"))
    a = p.parse_args(argv)
    from mpi4py import MPI

    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("contact_maps.py runs on one process (the states are small)")
    check_same_packing(a.runs)
    states = [snapshot(run, a.phi) for run in a.runs]  # all found before any analysis
    rows, analyses = [], []
    for run, state in zip(a.runs, states, strict=True):  # a loop, not a generator: mpi4py
        r, analysis = row(run, state)  # hangs freeing a mesh's communicator in a generator
        rows.append(r)                 # frame that an exception is leaving
        analyses.append(analysis)
    labels = [LABELS.get(r["contact"], r["contact"])
              + (f", d̂ = {r['barrier_width']:g}" if r["barrier_width"] != "" else "")
              for r in rows]
    figure = pressure_maps(analyses, a.out, labels)
    table = a.out.with_suffix(".csv")
    with table.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    for r in rows:
        print(f"{r['contact']:>15}: φ = {r['phi']:.4f}, Π = {r['pressure']:.3f}, empty "
              f"{100 * r['skin_fraction']:.2f} %, A = {r['slip_A']:.3f} ± {r['slip_A_ci']:.3f}, "
              f"B (vertices) = {r['strain_B_vertex']:.3f}, "
              f"Delaunay s.d. {r['delaunay_std']:.3f}")
    print("wrote", figure, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
