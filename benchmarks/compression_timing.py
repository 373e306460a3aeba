"""Time per compression step and per run, against N, from finished (or partial) runs.

Reads every ``run.json`` + ``compression.csv`` below the given folders (the sweep's output),
and writes ``OUT.md`` with, per N: runs, steps to the last state, SNES iterations per step,
seconds per step (mean, median, max), seconds per SNES iteration, and seconds per run (only
runs that reached their target). A log-log fit of the time per step against the number of
dofs gives the scaling exponent when two or more N are present.

    python benchmarks/compression_timing.py results/sweep results/sweep36 [--out results/TIMING]

A tool over run folders the user made, not a registered benchmark: its table is written
beside those runs (default ``<first folder>/TIMING.md``), never into ``benchmarks/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
from collections import defaultdict
from pathlib import Path

import harness
import numpy as np


def collect(folders: list[Path]) -> list[dict]:
    runs = []
    for folder in folders:
        for run_json in sorted(folder.glob("**/run.json")):
            table = run_json.parent / "compression.csv"
            if not table.exists():
                continue
            info = json.loads(run_json.read_text())
            with open(table) as f:
                rows = list(csv.DictReader(f))
            if len(rows) < 2:
                continue
            cfg = info["parameters"]["config"]
            runs.append({
                "N": cfg["n"] ** 2, "n_omega": cfg["n_omega"], "seed": cfg["seed"],
                "dofs": info.get("mesh", {}).get("dofs", np.nan),
                "status": info.get("status"), "wall_s": info.get("wall_s", np.nan),
                "step_s": np.array([float(r["wall_s"]) for r in rows[1:]]),
                "its": np.array([int(r["snes_iterations"]) for r in rows[1:]]),
                "pressure": float(rows[-1]["pressure"]),
            })
    return runs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folders", nargs="+", type=Path)
    p.add_argument("--out", type=Path, default=None, help="default: FOLDERS[0]/TIMING")
    a = p.parse_args(argv)
    out = a.out if a.out is not None else a.folders[0] / "TIMING"
    runs = collect(a.folders)
    by_n = defaultdict(list)
    for r in runs:
        by_n[r["N"]].append(r)
    lines = [f"machine: {platform.node()} ({platform.processor() or platform.machine()}), "
             f"python {platform.python_version()}", "",
             "| N | dofs | runs (done) | steps | SNES its/step | s/step mean | s/step median "
             "| s/step max | s/SNES it | s/run (done) | last Π |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    fit_x, fit_y = [], []
    for N in sorted(by_n):
        rs = by_n[N]
        steps = np.concatenate([r["step_s"] for r in rs])
        its = np.concatenate([r["its"] for r in rs])
        done = [r["wall_s"] for r in rs if r["status"] == "completed"]
        dofs = np.nanmean([r["dofs"] for r in rs])
        lines.append(
            f"| {N} | {dofs:.0f} | {len(rs)} ({len(done)}) | {steps.size} | {its.mean():.1f} | "
            f"{steps.mean():.2f} | {np.median(steps):.2f} | {steps.max():.1f} | "
            f"{steps.sum() / its.sum():.3f} | "
            f"{(np.mean(done) if done else float('nan')):.0f} | "
            f"{min(r['pressure'] for r in rs):.2f}–{max(r['pressure'] for r in rs):.2f} |")
        fit_x.append(dofs)
        fit_y.append(steps.sum() / its.sum())
    if len(fit_x) >= 2:
        slope = harness.fit_exponent(fit_x, fit_y)
        lines.append(f"\ntime per SNES iteration ∝ dofs^{slope:.2f}")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
