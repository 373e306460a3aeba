"""Cost against the number of particles and of MPI ranks.

For N = n² particles (NΩ = 1/133, default resolution, seed 1) one compression from jamming to
Π = 0.5 NkT, with μ (strain step and linear response) at every state, run as its own process
(``mpiexec -n P`` for P ranks). From its table: seconds per equilibrium (per compression
step: the relaxation after the affine step, including its inertia check), seconds per SNES
iteration, seconds per μ (both routes), and the peak resident memory of the process (per
rank). Exponents come from least-squares fits of log time against log dofs.

    python benchmarks/scaling.py [--sizes 4,6,8,12] [--ranks 1,2] [--report-only]
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from hydrogel_dolfinx.ensemble import load_run

OUT = Path("benchmarks/output/scaling")
TARGET = 0.5
N_OMEGA = "1/133"


def run_one(n: int, ranks: int) -> Path:
    path = OUT / "runs" / f"n{n}_np{ranks}"
    info = path / "run.json"
    if info.exists() and json.loads(info.read_text()).get("status") == "completed":
        return path
    venv_bin = Path(sys.executable).parent
    cmd = [sys.executable, "-m", "hydrogel_dolfinx.cli", "compress", "--n", str(n),
           "--seed", "1", "--n-omega", N_OMEGA, "--target-pressure", str(TARGET),
           "--out", str(path), "--quiet", "--no-progress", "--snapshots", ""]
    if ranks > 1:
        cmd = [str(venv_bin / "mpiexec"), "-n", str(ranks), *cmd]
    if info.exists():
        cmd.append("--resume")
    path.parent.mkdir(parents=True, exist_ok=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    with open(path.parent / f"{path.name}.log", "a") as log:
        subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=False)
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    (path / "process.json").write_text(json.dumps({
        "wall_s": time.perf_counter() - t0,
        # ru_maxrss (kB) is the largest single child: one rank, not the sum
        "peak_rss_MB_per_rank": (peak if peak > before else float("nan")) / 1024.0}))
    return path


def measure(path: Path) -> dict:
    run = load_run(path)
    c = run["columns"]
    steps = slice(1, None)  # row 0: jamming stage + first relaxation
    proc = json.loads((path / "process.json").read_text()) if (
        path / "process.json").exists() else {}
    its = c["snes_iterations"][steps]
    wall = c["wall_s"][steps]
    mu = c["shear_wall_s"][steps]
    return {
        "status": run["status"], "dofs": run["info"]["mesh"]["dofs"],
        "surface_nodes": run["info"]["mesh"]["surface_nodes"], "states": int(wall.size),
        "s_per_equilibrium": float(np.median(wall)), "s_per_iteration": float(
            np.sum(wall) / max(np.sum(its), 1)), "its_per_equilibrium": float(np.mean(its)),
        "s_per_mu": float(np.median(mu[mu > 0])) if np.any(mu > 0) else float("nan"),
        "run_s": float(run["info"].get("wall_s", np.nan)),
        "peak_rss_MB_per_rank": proc.get("peak_rss_MB_per_rank", float("nan")),
    }


def fit_exponent(x, y) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (y > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def report(sizes, ranks) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = {}
    for n in sizes:
        for p in ranks:
            path = OUT / "runs" / f"n{n}_np{p}"
            if (path / "compression.csv").exists():
                rows[(n, p)] = measure(path)
    lines = [f"NΩ = {N_OMEGA}, seed 1, default resolution, jamming → Π = {TARGET:g} NkT; "
             f"machine {platform.node()} ({platform.machine()}, 2 cores). Medians over the "
             "compression states; s/iteration = total step time / total SNES iterations.", "",
             "| N | ranks | dofs | surface nodes | states | status | s/equilibrium | "
             "SNES its/equilibrium | s/iteration | s/μ (both routes) | run (s) | peak RSS/rank "
             "(MB) |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (n, p), r in rows.items():
        lines.append(
            f"| {n * n} | {p} | {r['dofs']} | {r['surface_nodes']} | {r['states']} | "
            f"{r['status']} | {r['s_per_equilibrium']:.3g} | {r['its_per_equilibrium']:.3g} | "
            f"{r['s_per_iteration']:.3g} | {r['s_per_mu']:.3g} | {r['run_s']:.0f} | "
            f"{r['peak_rss_MB_per_rank']:.0f} |")
    for n in sizes:
        for p in ranks:
            path = OUT / "runs" / f"n{n}_np{p}"
            if (path / "run.json").exists() and (n, p) not in rows:
                status = json.loads((path / "run.json").read_text()).get("status")
                lines.append(f"| {n * n} | {p} | | | 0 | {status}: no state past jamming "
                             "converged (see the run's log) | | | | | | |")
    # only finished runs enter the fit: an interrupted one may have run beside other jobs
    serial = {n: r for (n, p), r in rows.items() if p == 1 and r["status"] == "completed"}
    dofs = [r["dofs"] for r in serial.values()]
    lines += ["", f"Fitted exponents (time ∝ dofs^b, serial, completed runs: N = "
              f"{', '.join(str(n * n) for n in serial)}): "
              f"per equilibrium b = {fit_exponent(dofs, [r['s_per_equilibrium'] for r in serial.values()]):.2f}, "  # noqa: E501
              f"per SNES iteration b = {fit_exponent(dofs, [r['s_per_iteration'] for r in serial.values()]):.2f}, "  # noqa: E501
              f"per μ b = {fit_exponent(dofs, [r['s_per_mu'] for r in serial.values()]):.2f}."]
    for n in sizes:
        if (n, 1) in rows and (n, 2) in rows:
            a, b = rows[(n, 1)], rows[(n, 2)]
            lines.append(f"2-rank speed-up at N = {n * n}: per SNES iteration "
                         f"{a['s_per_iteration'] / b['s_per_iteration']:.2f}, per run "
                         f"{a['run_s'] / b['run_s']:.2f}.")
    fig, ax = plt.subplots(figsize=(5.2, 3.8))
    for key, label in (("s_per_equilibrium", "per equilibrium"),
                       ("s_per_iteration", "per SNES iteration"), ("s_per_mu", "per μ")):
        ax.loglog(dofs, [r[key] for r in serial.values()], "o-", label=label)
    ax.set_xlabel("dofs")
    ax.set_ylabel("wall time (s), 1 rank")
    ax.legend(fontsize=8)
    fig.tight_layout()
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT / "scaling.png", dpi=110)
    path = OUT / "scaling.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="4,6,8,12", help="particles per side")
    p.add_argument("--ranks", default="1,2")
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args(argv)
    sizes = [int(s) for s in a.sizes.split(",")]
    ranks = [int(s) for s in a.ranks.split(",")]
    if not a.report_only:
        for n in sizes:
            for r in ranks:
                # two ranks only where the problem is large enough to matter
                if r == 1 or n == max(s for s in sizes if s <= 8):
                    run_one(n, r)
    print(report(sizes, ranks))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
