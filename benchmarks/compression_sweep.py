"""Compression sweeps over N, NΩ and seeds: Π(φ) against the monolith, cost and stability.

Each run is one ``hydrogel-dolfinx compress`` process (resumable: an interrupted sweep
continues where it stopped). The summary is written to ``OUT/summary.md`` and
``OUT/summary.csv`` and the figure to ``OUT/pressure_phi.png``.

    python benchmarks/compression_sweep.py --n 4,6 --n-omega 1/20,1/133,1/754 --seeds 1,2,3 \\
        --target-pressure 10 --out results/sweep --workers 2

A tool over run folders the user makes, not a registered benchmark: it writes into ``--out``,
never into ``benchmarks/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from hydrogel_dolfinx.cli import parse_fraction
from hydrogel_dolfinx.plots.curves import pressure_phi_figure
from hydrogel_dolfinx.protocols.ensemble import launch, run_dir


def summarise(path: Path, n: int, n_omega: str, seed: int) -> dict:
    info = json.loads((path / "run.json").read_text()) if (path / "run.json").exists() else {}
    rows = []
    if (path / "compression.csv").exists():
        with open(path / "compression.csv") as f:
            rows = list(csv.DictReader(f))
    P = np.array([float(r["pressure"]) for r in rows])
    Pm = np.array([float(r["pressure_monolith"]) for r in rows])
    its = np.array([int(r["snes_iterations"]) for r in rows])
    neg = np.array([int(r["negative_eigenvalues"]) for r in rows])
    sel = P >= 0.5
    dev = np.abs(P[sel] / Pm[sel] - 1.0) if sel.any() else np.array([np.nan])
    last = rows[-1] if rows else {}
    mu_s = np.array([float(r.get("mu_step") or "nan") for r in rows])
    mu_l = np.array([float(r.get("mu_linear") or "nan") for r in rows])
    ok = np.isfinite(mu_s) & np.isfinite(mu_l) & (mu_l > 0)
    route_dev = np.abs(mu_s[ok] / mu_l[ok] - 1.0)
    return {
        "N": n * n, "n_omega": n_omega, "seed": seed,
        "status": info.get("status", "missing"),
        "steps": len(rows),
        "phi_final": float(last.get("phi", "nan")),
        "pressure_final": float(last.get("pressure", "nan")),
        "max_rel_dev_pressure_ge_0.5": float(np.max(dev)),
        "mean_rel_dev_pressure_ge_0.5": float(np.mean(dev)),
        "snes_its_mean": float(its[1:].mean()) if its.size > 1 else float("nan"),
        "snes_its_max": int(its.max()) if its.size else -1,
        "negative_eigenvalues_max": int(neg.max()) if neg.size else -1,
        "skin_fraction_final": float(last.get("skin_fraction", "nan")),
        "mu_final": float(mu_s[-1]) if mu_s.size else float("nan"),
        "mu_max": float(np.nanmax(mu_s)) if np.isfinite(mu_s).any() else float("nan"),
        "mu_routes_median_rel_diff": float(np.median(route_dev)) if route_dev.size
        else float("nan"),
        "mu_step_failed": int(np.sum(np.isnan(mu_s) & np.isfinite(mu_l))),
        "wall_s": float(info.get("wall_s", np.nan)),
        "path": str(path),
        "_phi": [float(r["phi"]) for r in rows], "_pressure": P.tolist(),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", default="4,6")
    p.add_argument("--n-omega", default="1/20,1/133,1/754")
    p.add_argument("--seeds", default="1,2,3")
    p.add_argument("--target-pressure", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=Path("results/sweep"))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--report-only", action="store_true", help="summarise the runs on disk")
    p.add_argument("--resolution", default="coarse",
                   help="mesh preset of every run (coarse: the mesh of RESULTS_compression.md)")
    p.add_argument("extra", nargs="*", help="extra options passed to compress (after --)")
    a = p.parse_args(argv)
    extra = ["--resolution", a.resolution, *a.extra]
    jobs = [(int(n), no, int(s)) for n in a.n.split(",") for no in a.n_omega.split(",")
            for s in a.seeds.split(",")]
    t0 = time.perf_counter()
    if a.report_only:
        results = [summarise(run_dir(a.out, *j), *j) for j in jobs
                   if (run_dir(a.out, *j) / "run.json").exists()]
    else:
        with ThreadPoolExecutor(a.workers) as pool:
            results = list(pool.map(
                lambda j: summarise(launch(a.out, *j, a.target_pressure, extra), *j), jobs))
    write_summary(a.out, results, time.perf_counter() - t0)
    return 0 if all(r["status"] == "completed" for r in results) else 1


def write_summary(out: Path, results: list[dict], wall: float) -> None:
    keys = [k for k in results[0] if not k.startswith("_")]
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(results)
    cols = ["N", "n_omega", "seed", "status", "steps", "phi_final", "pressure_final",
            "max_rel_dev_pressure_ge_0.5", "snes_its_mean", "snes_its_max",
            "negative_eigenvalues_max", "skin_fraction_final", "mu_final", "mu_max",
            "mu_routes_median_rel_diff", "mu_step_failed", "wall_s"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in results:
        cells = []
        for c in cols:
            v = r[c]
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    lines.append(f"\nsweep wall time {wall:.0f} s")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    runs = [{"n_omega": parse_fraction(r["n_omega"]), "phi": r["_phi"],
             "pressure": r["_pressure"], "label": f"N={r['N']} NΩ={r['n_omega']} s{r['seed']}"}
            for r in results if r["_phi"]]
    if runs:
        pressure_phi_figure(out / "pressure_phi.png", runs)
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
