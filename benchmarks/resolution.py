"""Discretisation and contact parameters: what Π, φ, μ and the skin depend on, and at what cost.

Each variant is a full compression of the same packing (N = 16, NΩ = 1/133, seeds 1 and 2)
from jamming to Π = 6.5 NkT, with μ (strain step, ε = 1e-4) at every state. Π, φ, μ and the
skin fraction are read at Π = 2 and Π = 6 NkT by linear interpolation in Π between the two
states around it (the table has a state every ΔΠ ≤ 0.5, so the interpolation error is far
below the differences studied). Variants:

* **surface spacing** h = 0.15, 0.1, 0.07, 0.05 at R = 6h (the skin shrinks with h: this is
  the approach to the sharp-contact limit the model is meant to represent);
* **interior grading** off (uniform h) at h = 0.1 (P2 is not a variant: with the node-pair
  contact a P2 surface element folds, see ``savings.py`` and ``fixed_packing.py``);
* **contact law** at h = 0.1: V0 × 0.1 and × 10, a = 8 and 16, cut-off rc/R = 1.25 and 2.

Errors are taken against the finest spacing (h = 0.05) and, for the spacing series, also
estimated by Richardson extrapolation from h = 0.1, 0.07, 0.05 (:func:`harness.richardson`).
Wall time per run is the compression's own (run.json), including μ at every state; as these
runs share the cores with other jobs, the cost axis of the figure is the load-independent
dofs × SNES iterations.

    python benchmarks/resolution.py [--workers 2] [--seeds 1,2] [--report-only]

Raw results: ``benchmarks/data/resolution.json`` (per run: status, dofs, wall time, dofs × SNES
iterations, and φ, μ, skin fraction at each Π level); the report is made from it alone.
"""

from __future__ import annotations

import harness
import numpy as np

NAME = "resolution"
OUT = harness.OUTPUT / NAME
N_OMEGA = "1/133"
TARGET = 6.5
LEVELS = (2.0, 6.0)
QUANTITIES = ("phi", "mu_step", "skin_fraction")

# name -> extra CLI options
VARIANTS = {  # in the order they run: the cheap and most informative first
    "h0.15": ["--surface-spacing", "0.15", "--contact-range", "6"],
    "h0.10": ["--surface-spacing", "0.1", "--contact-range", "6"],
    "h0.07": ["--surface-spacing", "0.07", "--contact-range", "6"],
    "h0.05": ["--surface-spacing", "0.05", "--contact-range", "6"],
    "V0x0.1": ["--contact-strength", "0.1"],
    "V0x10": ["--contact-strength", "10"],
    "a8": ["--contact-exponent", "8"],
    "a16": ["--contact-exponent", "16"],
    "rc1.25": ["--cutoff", "1.25"],
    "rc2.0": ["--cutoff", "2.0"],
    "uniform_h0.10": ["--surface-spacing", "0.1", "--contact-range", "6",
                      "--interior-spacing", "0.1"],
}
SPACING = {"h0.15": 0.15, "h0.10": 0.10, "h0.07": 0.07, "h0.05": 0.05}
REFERENCE = "h0.05"
BASE = "h0.10"


def at_pressure(columns: dict, level: float) -> dict | None:
    """Quantities interpolated linearly in Π at Π = level (None if the run does not reach
    it). Π increases monotonically along a compression."""
    P = columns["pressure"]
    i = int(np.searchsorted(P, level))
    if i == 0 or i >= P.size:
        return None
    w = (level - P[i - 1]) / (P[i] - P[i - 1])
    return {q: float((1 - w) * columns[q][i - 1] + w * columns[q][i]) for q in QUANTITIES}


def compress_all(seeds, workers: int) -> dict:
    """Every (variant, seed) compression, ``workers`` at a time: {key: run folder}."""
    from concurrent.futures import ThreadPoolExecutor

    from hydrogel_dolfinx.protocols.ensemble import launch

    jobs = [(name, seed) for seed in seeds for name in VARIANTS]
    with ThreadPoolExecutor(workers) as pool:
        paths = list(pool.map(lambda j: launch(
            OUT / "runs", 4, N_OMEGA, j[1], TARGET, name=f"{j[0]}_seed{j[1]}",
            extra=["--resolution", "coarse", *VARIANTS[j[0]], "--snapshots", ""]), jobs))
    harness.check_runs(paths)
    return {f"{name}_seed{seed}": p for (name, seed), p in zip(jobs, paths, strict=True)}


def run(args) -> None:
    from hydrogel_dolfinx.analysis.statistics import load_run

    runs = {}
    for key, path in compress_all([int(s) for s in args.seeds.split(",")],
                                  args.workers).items():
        run = load_run(path)
        dofs = run["info"].get("mesh", {}).get("dofs")
        runs[key] = {"variant": key.rsplit("_seed", 1)[0], "seed": int(key.rsplit("_seed")[1]),
                     "status": run["status"], "wall_s": run["info"].get("wall_s"), "dofs": dofs,
                     # load-independent cost: dofs × SNES iterations of the compression
                     "work": float(np.nansum(run["columns"]["snes_iterations"])) * dofs,
                     "at": {f"{lvl}": at_pressure(run["columns"], lvl) for lvl in LEVELS}}
    old = harness.read_data(NAME, required=False) or {}
    harness.write_data(NAME, {"levels": list(LEVELS), "runs": {**old.get("runs", {}), **runs}})


def _run_rows(runs: dict, level: str) -> list:
    rows = []
    for e in runs.values():
        # spacing series against the finest spacing; every other variant against the
        # default it modifies (same h), so the column is what that one change does
        ref_name = REFERENCE if e["variant"] in SPACING else BASE
        v = e["at"][level]
        ref = runs.get(f"{ref_name}_seed{e['seed']}", {}).get("at", {}).get(level)
        head = [e["variant"], e["seed"], e["dofs"], f"{harness.num(e['wall_s']):.0f}",
                f"{e['work']:.3g}"]
        if v is None:
            rows.append([*head, f"not reached ({e['status']})", "", "", "", ""])
            continue
        err = ({q: abs(v[q] / ref[q] - 1) for q in ("phi", "mu_step")} if ref
               else {"phi": np.nan, "mu_step": np.nan})
        rows.append([*head, f"{v['phi']:.4f}", f"{v['mu_step']:.4f}", f"{v['skin_fraction']:.4f}",
                     f"{err['phi']:.2e}", f"{err['mu_step']:.2e}"])
    return rows


def _richardson_rows(runs: dict, level: str, seeds) -> list:
    rows = []
    for seed in seeds:
        series = [runs.get(f"{n}_seed{seed}", {}).get("at", {}).get(level)
                  for n in ("h0.10", "h0.07", "h0.05")]
        if any(s is None for s in series):
            continue
        for q in QUANTITIES:
            vals = [s[q] for s in series]
            ext, p = harness.richardson(vals, [0.1, 0.07, 0.05])
            rows.append([seed, q, ", ".join(f"{x:.4f}" for x in vals), f"{ext:.4f}", f"{p:.2f}",
                         f"{abs(vals[0] / ext - 1):.2e}", f"{abs(vals[2] / ext - 1):.2e}"])
    return rows


def report(args) -> list:
    data = harness.read_data(NAME)
    runs = {f"{n}_seed{s}": data["runs"][f"{n}_seed{s}"] for n in VARIANTS
            for s in sorted({r["seed"] for r in data["runs"].values()})
            if f"{n}_seed{s}" in data["runs"]}
    seeds = sorted({r["seed"] for r in runs.values()})
    lines = [f"N = 16, NΩ = {N_OMEGA}, seeds {', '.join(map(str, seeds))}; machine "
             f"{data['machine']['node']}. |Δ|: the spacing series relative to {REFERENCE}, "
             f"every other variant relative to {BASE} (the default it changes), same seed.", ""]
    for level in data["levels"]:
        key = f"{level}"
        lines += [f"### At Π = {level:g} NkT", "",
                  *harness.table(["variant", "seed", "dofs", "wall (s)", "dofs × SNES its", "φ",
                                  "μ", "skin", "|Δφ|/φ", "|Δμ|/μ"], _run_rows(runs, key)), "",
                  *harness.table(["seed", "quantity", "h = 0.1, 0.07, 0.05", "extrapolated",
                                  "order", "error of h = 0.1", "error of h = 0.05"],
                                 _richardson_rows(runs, key, seeds)), ""]
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force),
            figure(runs, data["levels"], seeds)]


def figure(runs: dict, levels, seeds):
    """Cost (dofs × SNES iterations) against the μ error, at each Π level."""
    fig = harness.figure(figsize=(5.2 * len(levels), 3.8))
    for ax, level in zip(fig.subplots(1, len(levels)), levels, strict=True):
        for e in runs.values():
            name, v = e["variant"], e["at"][f"{level}"]
            ref = runs.get(f"{REFERENCE}_seed{e['seed']}", {}).get("at", {}).get(f"{level}")
            if v is None or ref is None or name == REFERENCE or name not in (
                    *SPACING, "uniform_h0.10"):
                continue
            err = abs(v["mu_step"] / ref["mu_step"] - 1)
            ax.loglog(e["work"], max(err, 1e-6), "o" if e["seed"] == seeds[0] else "s",
                      color=f"C{list(VARIANTS).index(name)}",
                      label=name if e["seed"] == seeds[0] else None)
        ax.axhline(0.02, color="k", lw=0.6, ls=":")
        ax.axhline(0.005, color="k", lw=0.6, ls="--")
        ax.set_xlabel("cost per run: dofs × SNES iterations")
        ax.set_ylabel(f"|μ/μ({REFERENCE}) − 1| at Π = {level:g}")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return harness.save_figure(fig, OUT / f"{NAME}.png")


def options(p) -> None:
    p.add_argument("--seeds", default="1,2")
    p.add_argument("--workers", type=int, default=2)


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
