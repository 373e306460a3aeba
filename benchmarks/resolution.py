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
estimated by Richardson extrapolation from the three finest levels (observed order p from
the ratio of successive differences, h ratios 0.1/0.07/0.05). Wall time per run is the
compression's own (run.json), including μ at every state; as these runs share the cores with
other jobs, the cost axis of the figure is the load-independent dofs × SNES iterations.

    python benchmarks/resolution.py [--workers 2] [--seeds 1,2] [--report-only]
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import argparse
import json
import platform
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from hydrogel_dolfinx.analysis.statistics import load_run
from hydrogel_dolfinx.protocols.ensemble import launch

OUT = Path("benchmarks/output/resolution")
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


def run_all(seeds, workers: int) -> None:
    jobs = [(name, seed) for seed in seeds for name in VARIANTS]
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(lambda j: launch(OUT / "runs", 4, N_OMEGA, j[1], TARGET,
                                       extra=["--resolution", "coarse", *VARIANTS[j[0]],
                                              "--snapshots", ""],
                                       name=f"{j[0]}_seed{j[1]}"), jobs))


def at_pressure(run: dict, level: float) -> dict | None:
    """Quantities interpolated linearly in Π at Π = level (None if the run does not reach
    it). Π increases monotonically along a compression."""
    c = run["columns"]
    P = c["pressure"]
    i = int(np.searchsorted(P, level))
    if i == 0 or i >= P.size:
        return None
    w = (level - P[i - 1]) / (P[i] - P[i - 1])
    return {q: float((1 - w) * c[q][i - 1] + w * c[q][i]) for q in QUANTITIES}


def collect(seeds) -> dict:
    table = {}
    for name in VARIANTS:
        for seed in seeds:
            path = OUT / "runs" / f"{name}_seed{seed}"
            if not (path / "compression.csv").exists():
                continue
            run = load_run(path)
            its = run["columns"]["snes_iterations"]
            entry = {"status": run["status"], "wall_s": run["info"].get("wall_s", np.nan),
                     "dofs": run["info"].get("mesh", {}).get("dofs", np.nan),
                     # load-independent cost: dofs × SNES iterations of the compression
                     "work": float(np.nansum(its)) * run["info"].get("mesh", {}).get(
                         "dofs", np.nan)}
            for level in LEVELS:
                entry[level] = at_pressure(run, level)
            table[(name, seed)] = entry
    return table


def richardson(values: list[float], h: list[float]) -> tuple[float, float]:
    """(extrapolated value, observed order) from three levels h1 > h2 > h3 with constant-ish
    ratio; returns (nan, nan) when the differences do not shrink monotonically."""
    f1, f2, f3 = values
    d1, d2 = f1 - f2, f2 - f3
    if d1 == 0 or d2 == 0 or np.sign(d1) != np.sign(d2) or abs(d2) >= abs(d1):
        return float("nan"), float("nan")
    r = h[0] / h[1]
    p = np.log(abs(d1 / d2)) / np.log(r)
    return float(f3 - d2 / ((h[1] / h[2]) ** p - 1)), float(p)


def report(seeds) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = collect(seeds)
    lines = [f"N = 16, NΩ = {N_OMEGA}, seeds {', '.join(map(str, seeds))}; machine "
             f"{platform.node()}. |Δ|: the spacing series relative to {REFERENCE}, every other "
             f"variant relative to {BASE} (the default it changes), same seed.", ""]
    for level in LEVELS:
        lines += [f"### At Π = {level:g} NkT", "",
                  "| variant | seed | dofs | wall (s) | dofs × SNES its | φ | μ | skin | |Δφ|/φ "
                  "| |Δμ|/μ |", "|---|---|---|---|---|---|---|---|---|---|"]
        for (name, seed), e in table.items():
            # spacing series against the finest spacing; every other variant against the
            # default it modifies (same h), so the column is what that one change does
            ref_name = REFERENCE if name in SPACING else BASE
            v, ref = e[level], table.get((ref_name, seed), {}).get(level)
            if v is None:
                lines.append(f"| {name} | {seed} | {e['dofs']} | {e['wall_s']:.0f} | "
                             f"{e['work']:.3g} | not reached ({e['status']}) | | | | |")
                continue
            err = ({q: abs(v[q] / ref[q] - 1) for q in ("phi", "mu_step")} if ref
                   else {"phi": np.nan, "mu_step": np.nan})
            lines.append(f"| {name} | {seed} | {e['dofs']} | {e['wall_s']:.0f} | "
                         f"{e['work']:.3g} | {v['phi']:.4f} | {v['mu_step']:.4f} | "
                         f"{v['skin_fraction']:.4f} | {err['phi']:.2e} | {err['mu_step']:.2e} |")
        # Richardson on the spacing series, per seed
        lines += ["", "| seed | quantity | h = 0.1, 0.07, 0.05 | extrapolated | order | "
                  "error of h = 0.1 | error of h = 0.05 |", "|---|---|---|---|---|---|---|"]
        for seed in seeds:
            series = [table.get((n, seed), {}).get(level) for n in ("h0.10", "h0.07", "h0.05")]
            if any(s is None for s in series):
                continue
            for q in ("phi", "mu_step", "skin_fraction"):
                vals = [s[q] for s in series]
                ext, p = richardson(vals, [0.1, 0.07, 0.05])
                lines.append(
                    f"| {seed} | {q} | {', '.join(f'{x:.4f}' for x in vals)} | {ext:.4f} | "
                    f"{p:.2f} | {abs(vals[0] / ext - 1):.2e} | {abs(vals[2] / ext - 1):.2e} |")
        lines.append("")
    # wall time against error in μ (spacing series, uniform) at both levels
    fig, axes = plt.subplots(1, len(LEVELS), figsize=(5.2 * len(LEVELS), 3.8))
    for ax, level in zip(axes, LEVELS, strict=True):
        for (name, seed), e in table.items():
            v, ref = e[level], table.get((REFERENCE, seed), {}).get(level)
            if v is None or ref is None or name == REFERENCE or name not in (
                    *SPACING, "uniform_h0.10"):
                continue
            err = abs(v["mu_step"] / ref["mu_step"] - 1)
            ax.loglog(e["work"], max(err, 1e-6), "o" if seed == seeds[0] else "s",
                      color=f"C{list(VARIANTS).index(name)}",
                      label=name if seed == seeds[0] else None)
        ax.axhline(0.02, color="k", lw=0.6, ls=":")
        ax.axhline(0.005, color="k", lw=0.6, ls="--")
        ax.set_xlabel("cost per run: dofs × SNES iterations")
        ax.set_ylabel(f"|μ/μ({REFERENCE}) − 1| at Π = {level:g}")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT / "resolution.png", dpi=110)
    path = OUT / "resolution.md"
    path.write_text("\n".join(lines) + "\n")
    (OUT / "resolution.json").write_text(json.dumps(
        {f"{k[0]}_seed{k[1]}": v for k, v in table.items()}, default=float, indent=1))
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", default="1,2")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    OUT.mkdir(parents=True, exist_ok=True)
    if not a.report_only:
        run_all(seeds, a.workers)
    print(report(seeds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
