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

Raw results: ``benchmarks/data/scaling.json`` (per run: status, dofs, peak memory, the
per-state columns the figures are computed from, and the μ timing on its last state);
the report is made from it, and compares it with ``benchmarks/data/scaling_budget40.json``:
the same runs measured by the engine with a Newton budget of 40 iterations per solve phase
(before the default became 100, and before each rank computed only its own node-pair rows).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import harness
import numpy as np

NAME = "scaling"
OUT = harness.OUTPUT / NAME
TARGET = 0.5
N_OMEGA = "1/133"
COLUMNS = ("wall_s", "snes_iterations", "shear_wall_s", "phi", "pressure")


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
        raise harness.HarnessError(f"{path}: the saved state is not an equilibrium")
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


def collect(path: Path) -> dict:
    """The compact record of one run: what the report computes its figures from."""
    from hydrogel_dolfinx.analysis.statistics import load_run

    run = load_run(path)
    proc = path / "process.json"
    mu = path / "mu_timing.json"
    process = json.loads(proc.read_text()) if proc.exists() else {}
    return {"status": run["status"], "dofs": run["info"]["mesh"]["dofs"],
            "surface_nodes": run["info"]["mesh"]["surface_nodes"],
            "peak_rss_MB_per_rank": process.get("peak_rss_MB_per_rank"),
            # the whole process: mesh, compilation and rejected trial steps included
            "process_wall_s": process.get("wall_s"),
            "rejected_steps": run["info"].get("rejected_steps", 0),
            "columns": {k: run["columns"][k] for k in COLUMNS},
            "mu_timing": json.loads(mu.read_text()) if mu.exists() else None}


def _time_mu(sizes, ranks) -> None:
    """Both μ routes on the last state of every run not yet timed, each its own process."""
    for n in sizes:
        for r in ranks:
            path = OUT / "runs" / f"n{n}_np{r}"
            if not (path / "checkpoint.npz").exists() or (path / "mu_timing.json").exists():
                continue
            cmd = [sys.executable, str(Path(__file__).resolve()), "--time-mu-of", str(path)]
            if r > 1:
                cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(r), *cmd]
            print(f"N = {n * n}, {r} rank(s): timing μ on the last state ...", flush=True)
            subprocess.run(cmd, check=True)


def run(args) -> None:
    if args.time_mu_of is not None:
        time_mu_at_checkpoint(args.time_mu_of)
        raise SystemExit(0)
    sizes = [int(s) for s in args.sizes.split(",")]
    ranks = [int(s) for s in args.ranks.split(",")]
    if args.budget <= 0:
        raise harness.HarnessError("--budget must be positive")
    if not args.mu_at_checkpoint:
        for n in sizes:
            for r in ranks:
                if r == 1 or n >= 6:  # 2 ranks from N = 36 up: below, too small to split
                    run_one(n, r, args.budget)
    _time_mu(sizes, ranks)
    old = harness.read_data(NAME, required=False) or {}
    runs = dict(old.get("runs", {}))
    for n in sizes:
        for r in ranks:
            path = OUT / "runs" / f"n{n}_np{r}"
            if (path / "compression.csv").exists():
                runs[f"n{n}_np{r}"] = {"n": n, "ranks": r, **collect(path)}
    harness.write_data(NAME, {**old, "target": TARGET, "runs": runs})  # keeps the machines


def measure(run: dict, window: int | None = None) -> dict:
    """Cost figures of one run, over all its compression states or over the first `window`."""
    c = {k: np.array([harness.num(v) for v in run["columns"][k]]) for k in COLUMNS}
    steps = slice(1, None if window is None else 1 + window)  # row 0: jamming + relaxation
    its, wall, mu = c["snes_iterations"][steps], c["wall_s"][steps], c["shear_wall_s"][steps]
    return {
        "status": run["status"], "dofs": run["dofs"], "states": int(wall.size),
        "pressure": float(c["pressure"][steps][-1]) if wall.size else float("nan"),
        "first_s": float(c["wall_s"][0]), "first_its": int(c["snes_iterations"][0]),
        "s_per_equilibrium": float(np.median(wall)) if wall.size else float("nan"),
        "s_per_iteration": float(np.sum(wall) / max(np.sum(its), 1)),
        "its_per_equilibrium": float(np.mean(its)) if wall.size else float("nan"),
        "s_per_mu": float(np.median(mu[mu > 0])) if np.any(mu > 0) else float("nan"),
        # all accepted states, row 0 and μ included (rejected trial steps are not in the table)
        "run_s": float(np.nansum(c["wall_s"]) + np.nansum(c["shear_wall_s"])),
        "peak_rss_MB_per_rank": harness.num(run["peak_rss_MB_per_rank"]),
        "total_its": int(np.nansum(c["snes_iterations"])),  # the first state's too
        "process_s": harness.num(run.get("process_wall_s")),  # not in the earliest records
        "rejected": run.get("rejected_steps"),
    }


def shared_states(a: dict, b: dict) -> int:
    """How many leading compression states two runs share (same φ and Π)."""
    ca, cb = a["columns"], b["columns"]
    k = min(len(ca["phi"]), len(cb["phi"]))
    same = (np.isclose(ca["phi"][:k], cb["phi"][:k], rtol=1e-8, atol=0.0)
            & np.isclose(ca["pressure"][:k], cb["pressure"][:k], rtol=1e-6, atol=1e-12))
    return int(np.argmin(same)) if not same.all() else k


def shared_speedup(a: dict, b: dict) -> tuple[int, float, float]:
    """States shared by runs a (1 rank) and b, and b's speed-up over them (time, iteration)."""
    k = shared_states(a, b) - 1  # compression states past row 0
    if k < 1:
        return 0, float("nan"), float("nan")
    ma, mb = measure(a, k), measure(b, k)
    ta = ma["s_per_iteration"] * ma["its_per_equilibrium"]
    tb = mb["s_per_iteration"] * mb["its_per_equilibrium"]
    return k, ta / tb, ma["s_per_iteration"] / mb["s_per_iteration"]


def _row(n: int, p: int, r: dict) -> list:
    return [n * n, p, r["dofs"], r["states"], f"{r['pressure']:.3g}",
            f"{r['s_per_equilibrium']:.3g}", f"{r['its_per_equilibrium']:.3g}",
            f"{r['s_per_iteration']:.3g}", f"{r['s_per_mu']:.3g}"]


def _fits(rows: dict, mu: bool = True) -> str:
    dofs = [r["dofs"] for r in rows.values()]
    keys = [("s_per_equilibrium", "per equilibrium"), ("s_per_iteration", "per SNES iteration")]
    keys += [("s_per_mu", "per μ")] if mu else []
    return ", ".join(f"{label} b = "
                     f"{harness.fit_exponent(dofs, [r[key] for r in rows.values()]):.2f}"
                     for key, label in keys)


HEAD = ["N", "ranks", "dofs", "states", "Π reached", "s/equilibrium", "SNES its/equilibrium",
        "s/iteration", "s/μ (both routes)"]


def _every_state(runs: dict, first: dict, rows: dict) -> list[str]:
    table = []
    for (n, p), r in rows.items():
        process = f"{r['process_s']:.0f}" if np.isfinite(r["process_s"]) else ""
        table.append([*_row(n, p, r), r["status"], f"{r['first_s']:.0f} ({r['first_its']})",
                      f"{r['run_s']:.0f}", process,
                      "" if r["rejected"] is None else r["rejected"],
                      f"{r['peak_rss_MB_per_rank']:.0f}"])
    for key, run in runs.items():
        if key not in rows:  # stopped before its first compression state
            r = first.get(key)
            note = f"{r['first_s']:.0f} ({r['first_its']})" if r else "not finished"
            peak = f"{r['peak_rss_MB_per_rank']:.0f}" if r else ""
            table.append([key[0] ** 2, key[1], run["dofs"], 0, "", "", "", "", "",
                          f"{run['status']}: no compression state yet", note, "", "", "",
                          peak])
    # only finished runs enter this fit: an interrupted one may have run beside other jobs
    serial = {n: r for (n, p), r in rows.items() if p == 1 and r["status"] == "completed"}
    # time per SNES iteration hardly depends on the path, so unfinished runs count here
    every = {n: r for (n, p), r in rows.items() if p == 1}
    b = harness.fit_exponent([r["dofs"] for r in every.values()],
                             [r["s_per_iteration"] for r in every.values()])
    return ["### Every state of each run", "",
            *harness.table([*HEAD, "status", "first state: s (its)", "accepted states (s)",
                            "process (s)", "rejected steps", "peak RSS/rank (MB)"], table),
            "", "Accepted states: the time in the table's rows (μ included); process: the "
            "whole process over its segments (mesh, compilation and rejected trial steps "
            "too; blank where not recorded).", "",
            f"Fitted exponents (time ∝ dofs^b; serial completed runs, N = "
            f"{', '.join(str(n * n) for n in serial)}): {_fits(serial)}.",
            f"Per SNES iteration over every serial run, finished or not (N = "
            f"{', '.join(str(n * n) for n in every)}): b = {b:.2f}."]


WINDOW_MIN = 10  # states a run needs to enter the common window


def _window(runs: dict, rows: dict) -> tuple[list[str], dict]:
    """The first K compression states of every run with at least WINDOW_MIN of them (K: the
    shortest such run's count). A run stopped by its time budget a few states past jamming
    would otherwise shrink the window to those states, which hold no μ (none below
    Π = 0.01) and are the rearrangements that cost most at every N."""
    short = {k: r for k, r in rows.items() if r["states"] < WINDOW_MIN}
    window = min((r["states"] for k, r in rows.items() if k not in short), default=0)
    if window == 0:
        return [], {}
    win = {k: measure(runs[k], window) for k in rows if k not in short}
    serial = {n: r for (n, p), r in win.items() if p == 1}
    # μ is measured only above Π = 0.01 (a rigid packing): in a short window it rests on
    # one or two early states, or none, so it is fitted over complete runs only
    return ["", f"### The first {window} compression states of every run" if window > 1
            else "### The first compression state of every run", "",
            *harness.table(HEAD, [_row(n, p, r) for (n, p), r in win.items()]), "",
            f"Fitted exponents over this window (serial, N = "
            f"{', '.join(str(n * n) for n in serial)}): {_fits(serial, mu=False)}.",
            *([f"Left out (fewer than {WINDOW_MIN} states): "
               + ", ".join(f"N = {n * n} on {p} rank{'s' * (p > 1)} ({r['states']})"
                           for (n, p), r in short.items()) + "."] if short else [])], win


def _speedups(runs: dict, rows: dict, sizes) -> list[str]:
    lines = [""]
    for n in sizes:
        if (n, 1) in rows and (n, 2) in rows:
            k, per_state, per_it = shared_speedup(runs[(n, 1)], runs[(n, 2)])
            whole = rows[(n, 1)]["s_per_iteration"] / rows[(n, 2)]["s_per_iteration"]
            both = all(rows[(n, q)]["status"] == "completed" for q in (1, 2))
            run = (f"; whole run {rows[(n, 1)]['run_s'] / rows[(n, 2)]['run_s']:.2f}"
                   if both else "")
            shared = (f"over the {k} state{'s' * (k != 1)} both runs share {per_state:.2f} "
                      f"(time), {per_it:.2f} (per SNES iteration); " if k else
                      "no compression state on the same path in both runs; ")
            lines.append(f"2-rank speed-up at N = {n * n}: {shared}per SNES iteration over "
                         f"every state {whole:.2f}{run}.")
    return lines


MU_NOTE = ("Measured by `--mu-at-checkpoint`, the same way at every N: the state is loaded and "
           "re-equilibrated (setup), then μ by linear response and by the ε = 1e-4 step. Runs "
           "stopped early sit below Π = 0.01, where the protocol measures no μ; the in-run "
           "column (median over Π = 0.01–0.5) shows how little the cost depends on Π. A step "
           "whose μ differs from the linear response by more than 5 % set off a rearrangement "
           "(not tangent); its time is that of another computation and is left out of the fits.")


def _mu_section(runs: dict, first: dict, sizes) -> list[str]:
    timed = {k: r["mu_timing"] for k, r in sorted(runs.items()) if r["mu_timing"]}
    if not timed:
        return []
    rows, tangent = [], {}
    for (n, p), t in timed.items():
        tangent[(n, p)] = harness.is_tangent(t)
        step_s = harness.num(t["step_s"])
        step = (f"{step_s:.3g}" if tangent[(n, p)] else
                "failed" if t.get("step_error") else f"{step_s:.3g}, not tangent")
        rows.append([n * n, p, runs[(n, p)]["dofs"], f"{t['pressure']:.3g}",
                     f"{t['setup_s']:.0f}", f"{t['linear_s']:.3g}", step,
                     f"{t['linear_s'] + step_s:.3g}", f"{first[(n, p)]['s_per_mu']:.3g}",
                     f"{t['mu_linear']:.3g}", f"{harness.num(t['mu_step']):.3g}"])
    lines = ["", "### μ on the last saved state of every run", "", MU_NOTE, "",
             *harness.table(["N", "ranks", "dofs", "Π of the state", "setup (s)",
                             "μ linear (s)", "μ step (s)", "both (s)", "in-run both (s)",
                             "μ linear", "μ step"], rows)]
    serial = [n for (n, p) in timed if p == 1]
    if len(serial) > 1:
        dofs = np.array([runs[(n, 1)]["dofs"] for n in serial])
        ok = np.array([tangent[(n, 1)] for n in serial])
        lin = [timed[(n, 1)]["linear_s"] for n in serial]
        step = np.array([harness.num(timed[(n, 1)]["step_s"]) for n in serial])
        lines += ["", f"Fitted exponents of μ on the last state (serial, N = "
                  f"{', '.join(str(n * n) for n in serial)}): linear response b = "
                  f"{harness.fit_exponent(dofs, lin):.2f}; strain step b = "
                  f"{harness.fit_exponent(dofs[ok], step[ok]):.2f} (tangent states, N = "
                  f"{', '.join(str(n * n) for n, k in zip(serial, ok, strict=True) if k)})."]
    for n in sizes:
        if (n, 1) in timed and (n, 2) in timed:
            t1, t2 = timed[(n, 1)], timed[(n, 2)]
            same = np.isclose(t1["pressure"], t2["pressure"], rtol=1e-6)
            lines.append(f"2-rank speed-up of linear-response μ at N = {n * n} (each run's "
                         f"own last state{'' if same else ', not the same state'}): "
                         f"{t1['linear_s'] / t2['linear_s']:.2f}.")
    return lines


BEFORE = "scaling_budget40"


def _before_section(runs: dict, rows: dict) -> list[str]:
    """Each (N, ranks) of the earlier engine's data beside today's: what changed per run."""
    old = harness.read_data(BEFORE, required=False)
    if old is None:
        return []
    then = {(r["n"], r["ranks"]): measure(r) for r in old["runs"].values()}
    table = []
    for key in sorted(set(then) & set(rows)):
        a, b = then[key], rows[key]
        whole = (f"{a['run_s']:.0f} → {b['run_s']:.0f} ({a['run_s'] / b['run_s']:.2f}×)"
                 if a["status"] == b["status"] == "completed" else
                 f"{a['run_s']:.0f} ({a['status']}) → {b['run_s']:.0f} ({b['status']})")
        table.append([key[0] ** 2, key[1], f"{a['states']} → {b['states']}",
                      f"{a['total_its']} → {b['total_its']}",
                      f"{a['its_per_equilibrium']:.3g} → {b['its_per_equilibrium']:.3g}",
                      f"{a['s_per_iteration']:.3g} → {b['s_per_iteration']:.3g}",
                      f"{a['s_per_equilibrium']:.3g} → {b['s_per_equilibrium']:.3g}", whole])
    if not table:
        return []

    # exponents over the serial runs completed in both data sets, so both fit the same N
    done = [n for (n, p) in sorted(set(then) & set(rows)) if p == 1
            and then[(n, 1)]["status"] == rows[(n, 1)]["status"] == "completed"]
    ratio = {n: rows[(n, 1)]["s_per_iteration"] / then[(n, 1)]["s_per_iteration"]
               for (n, p) in sorted(set(then) & set(rows)) if p == 1}
    fit_lines = [f"One-rank s/iteration now against then (machine and path together): "
                 f"{', '.join(f'{v:.2f} (N = {n * n})' for n, v in ratio.items())}."
                 ] if ratio else []
    fit_lines += [f"Fitted exponents over the serial runs both completed (N = "
                 f"{', '.join(str(n * n) for n in done)}): then "
                 f"{_fits({n: then[(n, 1)] for n in done}, mu=False)}; now "
                 f"{_fits({n: rows[(n, 1)] for n in done}, mu=False)}."] if len(done) > 1 else []
    return ["", "### Against the engine with a Newton budget of 40", "",
            f"The same runs in `benchmarks/data/{BEFORE}.json` (measured on "
            f"{harness.machines_line(old)}): Newton budget 40 per solve phase, every rank "
            "computing the node-pair stiffness of every pair. Each cell: then → now; the last "
            "column is the time of the accepted states, the first state and μ included, "
            "rejected trial steps not (they are not in the tables). States and iterations do "
            "not depend on the machine; times do. On one rank the two engines do the same "
            "work per iteration of the same path, but the budget changes the path (which "
            "steps are halved, hence which states, line-search evaluations and contact pairs "
            "there are), so the one-rank s/iteration ratio mixes the two days' machine speed "
            "with the path: where it differs between sizes, no time ratio of this table "
            "measures the engine alone.", "",
            *harness.table(["N", "ranks", "states", "SNES its (accepted states)",
                            "SNES its/equilibrium", "s/iteration",
                            "s/equilibrium (median)", "accepted states (s)"], table), "",
            *fit_lines]


def report(args) -> list:
    data = harness.read_data(NAME)
    runs = {(r["n"], r["ranks"]): r for r in data["runs"].values()}
    runs = dict(sorted(runs.items()))
    sizes = sorted({n for n, _ in runs})
    first = {k: measure(r) for k, r in runs.items()}
    rows = {k: r for k, r in first.items() if r["states"] > 0}  # past the first state
    m = data["machine"]
    window, win = _window(runs, rows)
    lines = [f"NΩ = {N_OMEGA}, seed 1, coarse resolution (h = 0.1), jamming → Π = "
             f"{data['target']:g} NkT (large N: as far as the time budget went, resumable); "
             f"machine {m['node']} ({m['arch']}, {m['cores']} cores). Medians over the "
             "compression states; s/iteration = total step time / total SNES iterations.", "",
             *_every_state(runs, first, rows), *window, *_speedups(runs, rows, sizes),
             *_mu_section(runs, first, sizes), *_before_section(runs, rows)]
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force), figure(win)]


def figure(win: dict):
    """Time per equilibrium, per SNES iteration and per μ against dofs (the common window)."""
    fig = harness.figure(figsize=(5.2, 3.8))
    ax = fig.subplots()
    for (key, label), colour in zip((("s_per_equilibrium", "per equilibrium"),
                                     ("s_per_iteration", "per SNES iteration"),
                                     ("s_per_mu", "per μ")), ("C0", "C1", "C2"), strict=True):
        for p, style, alpha in ((1, "o-", 1.0), (2, "s--", 0.6)):
            group = [r for (n, q), r in win.items() if q == p]
            ax.loglog([r["dofs"] for r in group], [r[key] for r in group], style,
                      color=colour, alpha=alpha, label=f"{label}, {p} rank{'s' * (p > 1)}")
    ax.set_xlabel("dofs")
    ax.set_ylabel(f"wall time (s), first {min((r['states'] for r in win.values()), default=0)}"
                  " states")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return harness.save_figure(fig, OUT / f"{NAME}.png")


def options(p) -> None:
    p.add_argument("--sizes", default="4,6,8,12,16", help="particles per side")
    p.add_argument("--ranks", default="1,2")
    p.add_argument("--budget", type=float, default=1800.0,
                   help="seconds per run segment (default 1800; the run stays resumable)")
    p.add_argument("--mu-at-checkpoint", action="store_true",
                   help="only time both μ routes on the last state of every run of "
                        "--sizes/--ranks not yet timed so (runs nothing else)")
    p.add_argument("--time-mu-of", type=Path, help=argparse.SUPPRESS)  # the worker of it


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
