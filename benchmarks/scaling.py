"""Cost against the number of particles and of MPI ranks.

For N = n² particles (NΩ = 1/133, coarse resolution h = 0.1, seed 1) one compression from jamming to
Π = 0.5 NkT, with μ (strain step and linear response) at every state, run as its own process
(``mpiexec -n P`` for P ranks). From its table: seconds per equilibrium (per compression
step: the relaxation after the affine step, including its inertia check), seconds per SNES
iteration, seconds per μ (both routes), and the peak resident memory of the process (per
rank). Exponents come from least-squares fits of log time against log dofs.

Large packings need hours to reach Π = 0.5, so ``--budget S`` (default 1800) stops each run
segment after S seconds; it stays resumable (a later call continues it). To compare runs of
different lengths every figure is also given over a common window, the first K compression
states of every run, and the 2-rank speed-up over the states both runs share (same φ and Π:
the two runs follow the same path until a rearrangement goes another way). μ is measured
only above Π = 0.01 (a rigid packing), so a run stopped before that has no μ time;
``--mu-at-checkpoint`` times both routes on the last saved state of every run instead, the
one μ figure measured the same way at every N (and the per-μ exponent fitted over all N).

    python benchmarks/scaling.py [--sizes 4,6,8,12,16] [--ranks 1,2] [--budget S]
                                 [--report-only] [--mu-at-checkpoint]
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import argparse
import json
import os
import platform
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from hydrogel_dolfinx.analysis.statistics import load_run

OUT = Path("benchmarks/output/scaling")
TARGET = 0.5
N_OMEGA = "1/133"


def run_one(n: int, ranks: int, budget: float | None = None) -> Path:
    path = OUT / "runs" / f"n{n}_np{ranks}"
    info = path / "run.json"
    if info.exists() and json.loads(info.read_text()).get("status") == "completed":
        return path
    venv_bin = Path(sys.executable).parent
    cmd = [sys.executable, "-m", "hydrogel_dolfinx.cli", "compress", "--n", str(n),
           "--seed", "1", "--n-omega", N_OMEGA, "--target-pressure", str(TARGET),
           "--out", str(path), "--quiet", "--no-progress", "--snapshots", "",
           "--resolution", "coarse"]
    if ranks > 1:
        cmd = [str(venv_bin / "mpiexec"), "-n", str(ranks), *cmd]
    if info.exists():
        cmd.append("--resume")
    path.parent.mkdir(parents=True, exist_ok=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    with open(path.parent / f"{path.name}.log", "a") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            proc.wait(timeout=budget)
        except subprocess.TimeoutExpired:
            # the checkpoint is written atomically after every state: stopping loses at
            # most the state in progress, and --resume continues from the last one
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait()
            print(f"N = {n * n}, {ranks} rank(s): stopped after the {budget:g} s budget "
                  "(resumable)", flush=True)
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    record = path / "process.json"
    old = json.loads(record.read_text()) if record.exists() else {}
    # ru_maxrss (kB) is the largest single child: one rank, not the sum; a resumed run
    # keeps the largest over its segments
    segment_peak = (peak if peak > before else float("nan")) / 1024.0
    peaks = [v for v in (old.get("peak_rss_MB_per_rank"), segment_peak)
             if v is not None and np.isfinite(v)]
    record.write_text(json.dumps({
        "wall_s": (old.get("wall_s") or 0.0) + time.perf_counter() - t0,
        "peak_rss_MB_per_rank": max(peaks) if peaks else float("nan")}))
    return path


def time_mu_at_checkpoint(path: Path) -> None:
    """Both μ routes on the last saved state of the run ``path``, on every rank of
    COMM_WORLD; rank 0 writes ``mu_timing.json``. For runs stopped before μ is measured
    (Π < 0.01) this is the only μ time; for the others it checks that the cost of a μ hardly
    depends on Π (their in-run μ is at Π = 0.01–0.5)."""
    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.shear import (
        PackingStrain,
        shear_modulus_linear,
        shear_modulus_step,
    )
    from hydrogel_dolfinx.model import PackingModel

    comm = MPI.COMM_WORLD
    t0 = time.perf_counter()
    model = PackingModel.from_run(path, comm=comm)
    result = model.equilibrate()
    if not result.converged:
        raise RuntimeError(f"{path}: the saved state is not an equilibrium")
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    linear = shear_modulus_linear(PackingStrain(model)).mu
    t1 = time.perf_counter()
    try:  # the ε-step can set off a rearrangement that finds no sheared equilibrium
        step, error = shear_modulus_step(PackingStrain(model), 1e-4).mu, None
    except RuntimeError as err:
        step, error = float("nan"), str(err)
    t2 = time.perf_counter()
    record = {"ranks": comm.size, "pressure": model.observables()["pressure"], "setup_s": setup,
              "relax_iterations": result.iterations, "mu_linear": linear, "mu_step": step,
              "linear_s": t1 - t0, "step_s": t2 - t1 if error is None else float("nan"),
              "step_error": error}
    if comm.rank == 0:
        (path / "mu_timing.json").write_text(json.dumps(record, indent=1))


def measure(path: Path, window: int | None = None) -> dict:
    """Cost figures of one run, over all its compression states or over the first `window`."""
    run = load_run(path)
    c = run["columns"]
    steps = slice(1, None if window is None else 1 + window)  # row 0: jamming + relaxation
    proc = json.loads((path / "process.json").read_text()) if (
        path / "process.json").exists() else {}
    its = c["snes_iterations"][steps]
    wall = c["wall_s"][steps]
    mu = c["shear_wall_s"][steps]
    return {
        "status": run["status"], "dofs": run["info"]["mesh"]["dofs"],
        "surface_nodes": run["info"]["mesh"]["surface_nodes"], "states": int(wall.size),
        "pressure": float(c["pressure"][steps][-1]) if wall.size else float("nan"),
        "first_s": float(c["wall_s"][0]), "first_its": int(c["snes_iterations"][0]),
        "s_per_equilibrium": float(np.median(wall)), "s_per_iteration": float(
            np.sum(wall) / max(np.sum(its), 1)), "its_per_equilibrium": float(np.mean(its)),
        "s_per_mu": float(np.median(mu[mu > 0])) if np.any(mu > 0) else float("nan"),
        # all accepted states, row 0 and μ included (rejected trial steps are not in the table;
        # run.json's wall_s covers only the last segment of a resumed run)
        "run_s": float(np.sum(c["wall_s"]) + np.sum(c["shear_wall_s"])),
        "peak_rss_MB_per_rank": proc.get("peak_rss_MB_per_rank", float("nan")),
    }


def shared_states(a: Path, b: Path, rtol: float = 1e-8) -> int:
    """How many leading compression states two runs share (same φ and Π to `rtol`)."""
    ca, cb = load_run(a)["columns"], load_run(b)["columns"]
    k = min(ca["phi"].size, cb["phi"].size)
    same = (np.isclose(ca["phi"][:k], cb["phi"][:k], rtol=rtol, atol=0.0)
            & np.isclose(ca["pressure"][:k], cb["pressure"][:k], rtol=1e-6, atol=1e-12))
    return int(np.argmin(same)) if not same.all() else k


def shared_speedup(a: Path, b: Path) -> tuple[int, float, float]:
    """States shared by runs a (1 rank) and b, and b's speed-up over them (time, iteration)."""
    k = shared_states(a, b) - 1  # compression states past row 0
    if k < 1:
        return 0, float("nan"), float("nan")
    ma, mb = measure(a, k), measure(b, k)
    ta, tb = ma["s_per_iteration"] * ma["its_per_equilibrium"], (
        mb["s_per_iteration"] * mb["its_per_equilibrium"])
    return k, ta / tb, ma["s_per_iteration"] / mb["s_per_iteration"]


def fit_exponent(x, y) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (y > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def _row(n: int, p: int, r: dict) -> str:
    return (f"| {n * n} | {p} | {r['dofs']} | {r['states']} | {r['pressure']:.3g} | "
            f"{r['s_per_equilibrium']:.3g} | {r['its_per_equilibrium']:.3g} | "
            f"{r['s_per_iteration']:.3g} | {r['s_per_mu']:.3g} |")


def _fits(rows: dict, mu: bool = True) -> str:
    dofs = [r["dofs"] for r in rows.values()]
    keys = [("s_per_equilibrium", "per equilibrium"), ("s_per_iteration", "per SNES iteration")]
    keys += [("s_per_mu", "per μ")] if mu else []
    return ", ".join(f"{label} b = {fit_exponent(dofs, [r[key] for r in rows.values()]):.2f}"
                     for key, label in keys)


def report(sizes, ranks) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = {(n, p): OUT / "runs" / f"n{n}_np{p}" for n in sizes for p in ranks}
    first = {k: measure(v) for k, v in paths.items() if (v / "compression.csv").exists()}
    rows = {k: r for k, r in first.items() if r["states"] > 0}  # past the first state
    head = ("| N | ranks | dofs | states | Π reached | s/equilibrium | SNES its/equilibrium | "
            "s/iteration | s/μ (both routes) |")
    lines = [f"NΩ = {N_OMEGA}, seed 1, coarse resolution (h = 0.1), jamming → Π = {TARGET:g} NkT "
             "(large N: as far as the time budget went, resumable); machine "
             f"{platform.node()} ({platform.machine()}, 2 cores). Medians over the compression "
             "states; s/iteration = total step time / total SNES iterations.", "",
             "### Every state of each run", "",
             head + " status | first state: s (its) | accepted states (s) | peak RSS/rank "
             "(MB) |", "|---" * 13 + "|"]
    for (n, p), r in rows.items():
        lines.append(_row(n, p, r) + f" {r['status']} | {r['first_s']:.0f} ({r['first_its']}) "
                     f"| {r['run_s']:.0f} | {r['peak_rss_MB_per_rank']:.0f} |")
    for key, path in paths.items():
        if (path / "run.json").exists() and key not in rows:
            status = json.loads((path / "run.json").read_text()).get("status")
            r = first.get(key)
            note = (f"{r['first_s']:.0f} ({r['first_its']})" if r else "not finished")
            peak = f"{r['peak_rss_MB_per_rank']:.0f}" if r else ""
            lines.append(f"| {key[0] ** 2} | {key[1]} | {r['dofs'] if r else ''} | 0 | | | | | "
                         f"| {status}: no compression state yet | {note} | | {peak} |")
    # only finished runs enter this fit: an interrupted one may have run beside other jobs
    serial = {n: r for (n, p), r in rows.items() if p == 1 and r["status"] == "completed"}
    lines += ["", f"Fitted exponents (time ∝ dofs^b; serial completed runs, N = "
              f"{', '.join(str(n * n) for n in serial)}): {_fits(serial)}."]
    # time per SNES iteration hardly depends on the path, so unfinished runs count here
    every = {n: r for (n, p), r in rows.items() if p == 1}
    lines += [f"Per SNES iteration over every serial run, finished or not (N = "
              f"{', '.join(str(n * n) for n in every)}): b = "
              f"{fit_exponent([r['dofs'] for r in every.values()], [r['s_per_iteration'] for r in every.values()]):.2f}."]  # noqa: E501
    window = min((r["states"] for r in rows.values()), default=0)
    if window > 0:
        win = {k: measure(paths[k], window) for k in rows}
        lines += ["", (f"### The first {window} compression states of every run" if window > 1
                         else "### The first compression state of every run"), "",
                  head, "|---" * 9 + "|"]
        lines += [_row(n, p, r) for (n, p), r in win.items()]
        serial_win = {n: r for (n, p), r in win.items() if p == 1}
        # μ is measured only above Π = 0.01 (a rigid packing): in a short window it rests on
        # one or two early states, or none, so it is fitted over complete runs only
        lines += ["", f"Fitted exponents over this window (serial, N = "
                  f"{', '.join(str(n * n) for n in serial_win)}): "
                  f"{_fits(serial_win, mu=False)}."]
    else:
        serial_win = {}
    lines += [""]
    for n in sizes:
        if (n, 1) in rows and (n, 2) in rows:
            k, per_state, per_it = shared_speedup(paths[(n, 1)], paths[(n, 2)])
            whole = rows[(n, 1)]["s_per_iteration"] / rows[(n, 2)]["s_per_iteration"]
            both = all(rows[(n, q)]["status"] == "completed" for q in (1, 2))
            run = (f"; whole run {rows[(n, 1)]['run_s'] / rows[(n, 2)]['run_s']:.2f}"
                   if both else "")
            lines.append(f"2-rank speed-up at N = {n * n}: over the {k} state{'s' * (k != 1)} both "
                         "runs share "
                         f"{per_state:.2f} (time), {per_it:.2f} (per SNES iteration); per SNES "
                         f"iteration over every state {whole:.2f}{run}.")
    timed = {k: json.loads((v / "mu_timing.json").read_text()) for k, v in paths.items()
             if (v / "mu_timing.json").exists()}
    if timed:
        lines += ["", "### μ on the last saved state of every run", "",
                  "Measured by `--mu-at-checkpoint`, the same way at every N: the state is "
                  "loaded and re-equilibrated (setup), then μ by linear response and by the "
                  "ε = 1e-4 step. Runs stopped early sit below Π = 0.01, where the protocol "
                  "measures no μ; the in-run column (median over Π = 0.01–0.5) shows how "
                  "little the cost depends on Π. A step whose μ differs from the linear "
                  "response by more than 5 % set off a rearrangement (not tangent); its time "
                  "is that of another computation and is left out of the fits.", "",
                  "| N | ranks | dofs | Π of the state | setup (s) | μ linear (s) | μ step (s) | "
                  "both (s) | in-run both (s) | μ linear | μ step |", "|---" * 11 + "|"]
        tangent = {}
        for (n, p), t in sorted(timed.items()):
            r = first.get((n, p), {})
            tangent[(n, p)] = bool(abs(t["mu_step"] / t["mu_linear"] - 1) <= 0.05)
            step = (f"{t['step_s']:.3g}" if tangent[(n, p)] else
                    "failed" if t.get("step_error") else f"{t['step_s']:.3g}, not tangent")
            lines.append(f"| {n * n} | {p} | {r.get('dofs', '')} "
                         f"| {t['pressure']:.3g} | {t['setup_s']:.0f} | {t['linear_s']:.3g} | "
                         f"{step} | {t['linear_s'] + t['step_s']:.3g} | "
                         f"{r.get('s_per_mu', float('nan')):.3g} | "
                         f"{t['mu_linear']:.3g} | {t['mu_step']:.3g} |")
        serial_mu = {n: t for (n, p), t in sorted(timed.items()) if p == 1 and (n, p) in first}
        if len(serial_mu) > 1:
            dofs = np.array([first[(n, 1)]["dofs"] for n in serial_mu])
            ok = np.array([tangent[(n, 1)] for n in serial_mu])
            lin = [t["linear_s"] for t in serial_mu.values()]
            step = np.array([t["step_s"] for t in serial_mu.values()])
            lines += ["", f"Fitted exponents of μ on the last state (serial, N = "
                      f"{', '.join(str(n * n) for n in serial_mu)}): linear response b = "
                      f"{fit_exponent(dofs, lin):.2f}; strain step b = "
                      f"{fit_exponent(dofs[ok], step[ok]):.2f} (tangent states, N = "
                      f"{', '.join(str(n * n) for n, k in zip(serial_mu, ok, strict=True) if k)})."]
        for n in sizes:
            if (n, 1) in timed and (n, 2) in timed:
                t1, t2 = timed[(n, 1)], timed[(n, 2)]
                same = np.isclose(t1["pressure"], t2["pressure"], rtol=1e-6)
                lines.append(f"2-rank speed-up of linear-response μ at N = {n * n} (each run's "
                             f"own last state{'' if same else ', not the same state'}): "
                             f"{t1['linear_s'] / t2['linear_s']:.2f}.")
    fig, ax = plt.subplots(figsize=(5.2, 3.8))
    for (key, label), colour in zip((("s_per_equilibrium", "per equilibrium"),
                                     ("s_per_iteration", "per SNES iteration"),
                                     ("s_per_mu", "per μ")), ("C0", "C1", "C2"), strict=True):
        ax.loglog([r["dofs"] for r in serial_win.values()],
                  [r[key] for r in serial_win.values()], "o-", color=colour,
                  label=f"{label}, 1 rank")
        two = {n: r for (n, p), r in win.items() if p == 2} if window else {}
        ax.loglog([r["dofs"] for r in two.values()], [r[key] for r in two.values()], "s--",
                  color=colour, alpha=0.6, label=f"{label}, 2 ranks")
    ax.set_xlabel("dofs")
    ax.set_ylabel(f"wall time (s), first {window} states")
    ax.legend(fontsize=7)
    fig.tight_layout()
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT / "scaling.png", dpi=110)
    path = OUT / "scaling.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="4,6,8,12,16", help="particles per side")
    p.add_argument("--ranks", default="1,2")
    p.add_argument("--budget", type=float, default=1800.0,
                   help="seconds per run segment (default 1800; the run stays resumable)")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--mu-at-checkpoint", action="store_true",
                   help="only time both μ routes on the last state of every run of "
                        "--sizes/--ranks not yet timed so (runs nothing else)")
    p.add_argument("--time-mu-of", type=Path, help=argparse.SUPPRESS)  # the worker of it
    a = p.parse_args(argv)
    if a.time_mu_of is not None:
        time_mu_at_checkpoint(a.time_mu_of)
        return 0
    sizes = [int(s) for s in a.sizes.split(",")]
    ranks = [int(s) for s in a.ranks.split(",")]
    if a.budget is not None and a.budget <= 0:
        p.error("--budget must be positive")
    if not (a.report_only or a.mu_at_checkpoint):
        for n in sizes:
            for r in ranks:
                # 2 ranks from N = 36 up: below that the problem is too small to split
                if r == 1 or n >= 6:
                    run_one(n, r, a.budget)
    if a.mu_at_checkpoint:
        for n in sizes:
            for r in ranks:
                path = OUT / "runs" / f"n{n}_np{r}"
                if not (path / "checkpoint.npz").exists() or (path / "mu_timing.json").exists():
                    continue
                cmd = [sys.executable, str(Path(__file__).resolve()), "--time-mu-of", str(path)]
                if r > 1:
                    cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(r), *cmd]
                print(f"N = {n * n}, {r} rank(s): timing μ on the last state ...", flush=True)
                subprocess.run(cmd, check=False)
    print(report(sizes, ranks))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
