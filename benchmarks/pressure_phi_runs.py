"""Π(φ) of many compression runs against the monolith, and their relative deviation.

Reads every ``run.json`` + ``compression.csv`` below the given folders. Left panel: Π/NkT
against φ, one colour per NΩ (monolith as a line of that colour), open circles for 16
particles and crosses for 36; runs of the same N and NΩ at another surface spacing h get
squares and pluses (further ones triangles). Right panel: Π/Π_monolith − 1 against Π,
which is where the packings differ from a single gel (the skin and voids at low Π, the
facets' finite stiffness at high Π). A run that stopped below its target is drawn in grey
in the right panel.

    python benchmarks/pressure_phi_runs.py results/sweep16 results/ens36 results/coarse20 \\
        --seeds 1,2,3 --out docs/pressure_phi_runs.png

A tool over run folders the user made (it draws the README's figure), not a registered
benchmark.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hydrogel_dolfinx.analysis.statistics import load_run
from hydrogel_dolfinx.monolith import free_swelling_ratio, osmotic_pressure
from hydrogel_dolfinx.plots.curves import fraction_label

MARKERS = {16: "os^", 36: "x+v"}  # per N, for the 1st, 2nd, ... surface spacing of an NΩ


def collect(folders: list[Path], seeds: set[int] | None) -> list[dict]:
    runs = []
    for folder in folders:
        for run_json in sorted(folder.glob("**/run.json")):
            if not (run_json.parent / "compression.csv").exists():
                continue
            run = load_run(run_json.parent)
            cfg, col = run["config"], run["columns"]
            if (seeds is not None and cfg["seed"] not in seeds) or not col:
                continue
            runs.append({
                "N": cfg["n"] ** 2, "n_omega": cfg["n_omega"], "seed": cfg["seed"],
                "h": cfg["surface_spacing"], "status": run["status"], "phi": col["phi"],
                "pressure": col["pressure"], "monolith": col["pressure_monolith"],
            })
    return runs


def figure(runs: list[dict], path: Path) -> Path:
    fig = Figure(figsize=(10.5, 4.2), layout="constrained")
    ax, dev = fig.subplots(1, 2)
    materials = sorted({r["n_omega"] for r in runs}, reverse=True)
    colour = {n: f"C{k}" for k, n in enumerate(materials)}
    spacings: dict[tuple, list] = {}
    for r in runs:
        spacings.setdefault((r["N"], r["n_omega"]), [])
        if r["h"] not in spacings[(r["N"], r["n_omega"])]:
            spacings[(r["N"], r["n_omega"])].append(r["h"])
    labelled = set()
    for r in runs:
        c = colour[r["n_omega"]]
        key = (r["N"], r["n_omega"], r["h"])
        label = None
        if key not in labelled:
            labelled.add(key)
            label = (f"N = {r['N']}, NΩ = {fraction_label(r['n_omega'])}, "
                     f"h = {r['h']:.3g}")
        k = spacings[(r["N"], r["n_omega"])].index(r["h"])
        choices = MARKERS.get(r["N"], "^v<")
        marker = choices[min(k, len(choices) - 1)]
        face = c if marker in "x+" else "none"
        ax.plot(r["phi"], r["pressure"], linestyle="none", marker=marker, markersize=3.5,
                color=c, markerfacecolor=face, label=label, alpha=0.8)
        sel = r["pressure"] >= 0.05
        done = r["status"] == "completed"
        dev.plot(r["pressure"][sel], 100 * (r["pressure"][sel] / r["monolith"][sel] - 1),
                 marker=marker, markersize=3, linewidth=0.6, markerfacecolor=face,
                 color=c if done else "0.6", alpha=0.8)
    top = max(float(np.nanmax(r["pressure"])) for r in runs)
    for n_omega in materials:
        j0 = free_swelling_ratio(n_omega)
        phi = np.linspace(1.0, j0 * 0.999, 2000)
        pressure = osmotic_pressure(j0 / phi, n_omega)
        keep = pressure <= 1.15 * top
        ax.plot(phi[keep], pressure[keep], color=colour[n_omega], linewidth=1.2,
                label=f"monolith NΩ = {fraction_label(n_omega)}")
    ax.set_xlabel("volume fraction φ = J0 A_dry / A_gel")
    ax.set_ylabel("Cauchy osmotic pressure Π / NkT")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(frameon=False, fontsize="x-small")
    dev.axhline(0.0, color="k", linewidth=0.8)
    dev.axvline(0.5, color="0.5", linewidth=0.8, linestyle=":")
    dev.set_xscale("log")
    dev.set_xlabel("Π / NkT")
    dev.set_ylabel("Π / Π_monolith(φ) − 1  (%)")
    dev.grid(alpha=0.3)
    dev.set_title("grey: stopped below the target", fontsize="small")
    FigureCanvasAgg(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folders", nargs="+", type=Path)
    p.add_argument("--seeds", default="", help="comma list (default: every seed)")
    p.add_argument("--out", type=Path, default=Path("docs/pressure_phi_runs.png"))
    a = p.parse_args(argv)
    seeds = {int(s) for s in a.seeds.split(",") if s.strip()} or None
    runs = collect(a.folders, seeds)
    if not runs:
        raise SystemExit("no runs found below " + ", ".join(map(str, a.folders)))
    print(figure(runs, a.out), f"({len(runs)} runs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
