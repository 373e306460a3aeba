"""The numbers behind the μ(Π) figure of an ensemble: collapse, monotonicity, residual shear
stress, cost.

The ensemble (N = 36, seeds 1–5, NΩ = 1/20, 1/133, 1/754, to Π = 10 NkT) is compressed into
``benchmarks/output/ensemble_statistics/runs`` (resumable), or read from the runs that
``hydrogel-dolfinx ensemble`` left in ``--runs``; their per-state columns are the raw results
(``benchmarks/data/ensemble_statistics.json``), and the report
``benchmarks/output/ensemble_statistics/ensemble_N<N>.md`` is made from them alone:

* per NΩ: runs, how far each got, tangent states used / excluded (both μ routes within 5 %);
* μ near jamming (lowest bin and the lowest-Π states), the largest binned and single-state μ;
* monotonicity: bins whose mean is below the previous bin's by more than two combined
  standard errors (a dip the data resolve), and smaller dips;
* collapse over NΩ: per Π bin from 1 NkT up, (max − min) / mean of the NΩ means, where every
  NΩ has a mean; median and largest;
* residual shear stress σ_s = (σ̄xx − σ̄yy)/2 at the accepted states with Π ≥ 0.5 NkT: σ_s/Π
  mean and standard deviation, |σ_s/Π| median, 90th percentile and largest;
* cost: per run, the sum over its states of equilibrium and μ time (a resumed run counts
  every segment), Newton iterations per accepted state and the rejected steps; the ensemble
  total; and the wall time of each invocation of the ensemble command;
* the figure ``shear_modulus_N<N>.png`` (μ(Π) per NΩ, inset Π(φ)), drawn from the data.

The measurement is the README's ensemble command itself, timed::

    mpiexec -n 2 hydrogel-dolfinx ensemble --ranks-per-run 1 --n 6 --seeds 1-5 \
        --n-omega 1/20,1/133,1/754 --target-pressure 10 \
        --out benchmarks/output/ensemble_statistics/runs

run again after an interruption, it resumes the unfinished members. Each invocation's wall
time, and whether it started from an empty folder, is kept in ``runs/invocations.json`` the
moment the command ends, and copied into the data. The data file accumulates: a member in the
folder replaces its stored record, and members stored earlier whose folders are gone (runs
of another machine) keep theirs, so ``--seeds 5`` adds seed 5 to the stored ensemble.

    python benchmarks/ensemble_statistics.py [--n 6 --seeds 1-5 --ranks 2]
    python benchmarks/ensemble_statistics.py --runs results/ens36   # runs made elsewhere
    python benchmarks/ensemble_statistics.py --report-only
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path

import harness
import numpy as np

NAME = "ensemble_statistics"
OUT = harness.OUTPUT / NAME
COLUMNS = ("phi", "pressure", "mu_step", "mu_linear", "sigma_xx", "sigma_yy", "wall_s",
           "shear_wall_s", "snes_iterations")
TARGET = 10.0


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def _ensemble(args, out: Path, extra: Sequence[str] = ()) -> dict:
    """Run the ensemble command (with the options ``extra``) on ``args.ranks`` ranks, one
    member per rank; its record."""
    from hydrogel_dolfinx.cli import parse_seeds
    from hydrogel_dolfinx.protocols.ensemble import run_dir

    # fresh: none of the requested members had started (other members may be in the folder)
    fresh = not any((run_dir(out, args.n, t, s) / "run.json").exists()
                    for s in parse_seeds(args.seeds) for t in args.n_omega.split(","))
    cmd = [sys.executable, "-m", "hydrogel_dolfinx.cli", "ensemble", "--ranks-per-run", "1",
           "--n", str(args.n), "--seeds", args.seeds, "--n-omega", args.n_omega,
           "--target-pressure", f"{TARGET:g}", *extra, "--out", str(out)]
    if args.ranks > 1:
        cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(args.ranks), *cmd]
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(out / "ensemble.log", "a") as log:
        code = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=False).returncode
    # exit 1: some member ended short of the target (its reason is in its run.json), a
    # result; anything else is a failure of the command
    if code not in (0, 1):
        raise harness.HarnessError(f"the ensemble command exited with {code}; see "
                                   f"{harness.relative(out / 'ensemble.log')}")
    record = {"ranks": args.ranks, "seeds": args.seeds, "n_omega": args.n_omega,
              "options": list(extra),
              "fresh": fresh, "wall_s": time.perf_counter() - t0,
              "exit": code, "ended": time.strftime("%Y-%m-%dT%H:%M:%S"),
              "machine": harness.machine()}
    _save_invocation(out, record)
    return record


def _invocations(out: Path) -> list[dict]:
    path = out / "invocations.json"
    return json.loads(path.read_text()) if path.exists() else []


def _save_invocation(out: Path, record: dict) -> None:
    """Kept beside the runs at once, so that a failure while collecting them loses no
    timing; written atomically, under a lock (invocations may share the folder)."""
    path = out / "invocations.json"
    with harness.locked(out / ".invocations.lock"):
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps([*_invocations(out), record], indent=1))
        tmp.replace(path)


def _carried(args, name: str) -> dict:
    """The data stored so far, to be extended: a folder holds the runs of this machine only,
    so members measured by an earlier invocation whose runs are gone (a fresh machine) keep
    their stored record. An ensemble of other n or target is not mixed in."""
    earlier = harness.read_data(name, required=False)
    if earlier is None:
        return {"seeds": [], "n_omegas": [], "invocations": [], "not_run": [], "runs": {}}
    if earlier["n"] != args.n or earlier["target"] != TARGET:
        raise harness.HarnessError(
            f"{harness.relative(harness.data_path(name))} holds an ensemble of n = "
            f"{earlier['n']}, target {earlier['target']:g}: move it aside to measure "
            f"n = {args.n}")
    return earlier


def run(args) -> None:
    measure(args, NAME, OUT / "runs")


def measure(args, name: str, folder: Path, extra: Sequence[str] = (),
            columns: Sequence[str] = COLUMNS) -> None:
    """Run the ensemble command with the options ``extra`` into ``folder`` (or read
    ``args.runs``) and add its runs, with the per-state ``columns``, to the data ``name``."""
    from hydrogel_dolfinx.analysis.statistics import load_run
    from hydrogel_dolfinx.cli import parse_seeds
    from hydrogel_dolfinx.protocols.ensemble import run_dir

    seeds, n_omegas = parse_seeds(args.seeds), args.n_omega.split(",")
    out = args.runs or folder
    _carried(args, name)  # an ensemble of another n or target stops here, before any run
    if args.runs is None:
        _ensemble(args, out, extra)
    with harness.locked(out / ".collect.lock"):  # invocations sharing the folder collect in turn
        earlier = _carried(args, name)  # read again: another invocation may have added runs
        # invocations: the stored ones, then those of this folder not stored yet
        invocations = list(earlier["invocations"])
        invocations += [c for c in _invocations(out)
                        if c.get("ended") not in {e.get("ended") for e in invocations}]
        runs, not_run = dict(earlier["runs"]), []
        for seed in seeds:  # seed-major, as the command's
            for text in n_omegas:
                path = run_dir(out, args.n, text, seed)
                if not path.exists():
                    if path.name not in runs:  # never started (the command was stopped first)
                        not_run.append(path.name)
                    continue
                if not (path / "compression.csv").exists():
                    raise harness.HarnessError(f"{harness.relative(path)}: no compression table")
                r = load_run(path)
                shape = r["columns"]["pressure"].shape
                runs[path.name] = {
                    "n_omega_text": text, "n_omega": float(r["config"]["n_omega"]), "seed": seed,
                    "status": r["status"], "surface_spacing": r["config"]["surface_spacing"],
                    "dofs": r["info"].get("mesh", {}).get("dofs"),
                    "rejected_steps": r["info"].get("rejected_steps"),
                    "rejected_iterations": r["info"].get("rejected_iterations"),
                    "run_wall_s": r["info"].get("wall_s"),  # the whole run, rejected steps too
                    # the solver's --roundoff (runs before the option: plain)
                    "roundoff": r["config"].get("roundoff", "plain"),
                    "collected": time.strftime("%Y-%m-%d"),
                    "columns": {k: r["columns"].get(k, np.full(shape, np.nan)) for k in columns}}
        not_run += [m for m in earlier["not_run"] if m not in runs and m not in not_run]
        all_seeds = sorted({*earlier["seeds"], *seeds})
        all_n_omegas = sorted({*earlier["n_omegas"], *n_omegas}, key=Fraction, reverse=True)
        # seed-major, as the command's, whatever order the invocations came in
        order = {run_dir(Path(), args.n, t, s).name: (s, all_n_omegas.index(t))
                 for s in all_seeds for t in all_n_omegas}
        harness.write_data(name, {"n": args.n, "seeds": all_seeds, "n_omegas": all_n_omegas,
                                  "runs_in": harness.relative(Path(out)), "target": TARGET,
                                  "invocations": invocations,
                                  "not_run": sorted(not_run, key=order.get),
                                  "runs": dict(sorted(runs.items(),
                                                      key=lambda kv: order[kv[0]]))})


def _as_runs(data: dict) -> dict:
    """{NΩ text: [(seed, run as analysis.statistics.load_run gives it)]}."""
    runs = {t: [] for t in data["n_omegas"]}
    for r in data["runs"].values():
        columns = {k: np.array([harness.num(v) for v in r["columns"][k]]) for k in COLUMNS}
        runs[r["n_omega_text"]].append((r["seed"], {"config": {"n_omega": r["n_omega"]},
                                                    "columns": columns}))
    return runs


def report(args) -> list:
    data = harness.read_data(NAME)
    runs = _as_runs(data)
    lines = statistics(data, runs)
    n = data["n"] ** 2
    return [harness.write_report(OUT / f"ensemble_N{n}.md", lines, args.force),
            _figure(data, runs, OUT / f"shear_modulus_N{n}.png")]


def _figure(data: dict, runs: dict, path: Path) -> Path:
    """The CLI's μ(Π) figure (bin means ± s.e. per NΩ, inset Π(φ)), from the data alone."""
    from hydrogel_dolfinx.analysis.statistics import bin_by_pressure
    from hydrogel_dolfinx.plots.curves import shear_modulus_figure

    edges = np.arange(0.0, data["target"] + 1.0, 1.0)
    every = [r for group in runs.values() for _, r in group]
    return shear_modulus_figure(path, bin_by_pressure(every, edges), [
        {"n_omega": r["config"]["n_omega"], "phi": r["columns"]["phi"],
         "pressure": r["columns"]["pressure"]} for r in every])


def _dips(bins: list[dict]) -> tuple[int, int]:
    """Bins whose mean is below the previous bin's by more than two combined standard
    errors (a dip the data resolve), and smaller dips."""
    means = [b for b in bins if b["count"] > 1]
    dips = small = 0
    for prev, cur in zip(means[:-1], means[1:], strict=True):
        if cur["mean"] < prev["mean"]:
            if prev["mean"] - cur["mean"] > 2 * np.hypot(prev["stderr"], cur["stderr"]):
                dips += 1
            else:
                small += 1
    return dips, small


def _material_row(group: list, bins: list[dict], top: float) -> list:
    from hydrogel_dolfinx.plots.curves import fraction_label

    n_omega = float(group[0][1]["config"]["n_omega"])
    reached = [s for s, r in group if np.nanmax(r["columns"]["pressure"]) >= top - 1e-9]
    stopped = [f"seed {s}: {np.nanmax(r['columns']['pressure']):.2f}" for s, r in group
               if s not in reached]
    P = np.concatenate([r["columns"]["pressure"] for _, r in group])
    mu = np.concatenate([r["columns"]["mu_step"] for _, r in group])
    ok = np.concatenate([harness.tangent(r["columns"]["mu_linear"], r["columns"]["mu_step"])
                         for _, r in group])
    low = np.argsort(np.where(ok, P, np.inf))[:3]
    return [fraction_label(n_omega), len(group), len(reached), "; ".join(stopped) or "–",
            int(ok.sum()), int(sum(b["excluded"] for b in bins)), f"{bins[0]['mean']:.3f}",
            ", ".join(f"{mu[i]:.3f} (Π = {P[i]:.3f})" for i in low),
            f"{max(b['mean'] for b in bins if b['count'] > 1):.3f}",
            f"{np.nanmax(np.where(ok, mu, np.nan)):.3f}", *_dips(bins)]


def _collapse(runs: dict, by_material: dict, edges, top: float) -> list[str]:
    rows, spreads = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        row = [by_material[m].get(lo) for m in sorted(by_material, reverse=True)]
        # the means the table shows (two states or more), of every NΩ, and at least two NΩ
        values = [b["mean"] for b in row if b is not None and b["count"] > 1]
        spread = np.nan
        if lo >= 1.0 and len(values) == len(by_material) > 1:
            spread = (max(values) - min(values)) / np.mean(values)
            spreads.append(spread)
        rows.append([f"{lo:g}–{hi:g}", *(f"{b['mean']:.3f} ± {b['stderr']:.3f} ({b['count']})"
                                          if b is not None and b["count"] > 1 else "–"
                                          for b in row),
                     _pct(spread) if np.isfinite(spread) else "–"])
    lines = ["", "Collapse over NΩ, (max − min)/mean of the NΩ means per bin:", "",
             *harness.table(["Π bin", *(f"μ, NΩ = {t}" for t in runs), "spread"], rows)]
    if spreads:
        lines += ["", f"Spread over Π = 1–{top:g}: median {_pct(np.median(spreads))}, "
                      f"largest {_pct(np.max(spreads))}."]
    return lines


def _stress_and_cost(runs: dict) -> list[str]:
    ratios, absolute, cost = [], [], []
    for group in runs.values():
        for s, r in group:
            c = r["columns"]
            sel = c["pressure"] >= 0.5
            sigma_s = 0.5 * (c["sigma_xx"] - c["sigma_yy"])
            ratios.append(sigma_s[sel] / c["pressure"][sel])
            absolute.append(np.abs(sigma_s[sel]))
            shear = np.nan_to_num(c["shear_wall_s"])
            cost.append((r["config"]["n_omega"], s, float(np.nansum(c["wall_s"]) + shear.sum())))
    ratios, absolute = np.concatenate(ratios), np.concatenate(absolute)
    total = sum(c for *_, c in cost)
    return [*_stress_lines(ratios, absolute), *_cost_lines(cost, total)]


def _stress_lines(ratios, absolute) -> list[str]:
    return ["", f"Residual shear stress at {ratios.size} states with Π ≥ 0.5 NkT: σ_s/Π mean "
                f"{ratios.mean():.2e}, standard deviation {ratios.std(ddof=1):.2e}; |σ_s/Π| "
                f"median {_pct(np.median(np.abs(ratios)))}, 90th percentile "
                f"{_pct(np.quantile(np.abs(ratios), 0.9))}, largest "
                f"{_pct(np.abs(ratios).max())}; |σ_s| median {np.median(absolute):.3g} NkT, "
                f"largest {absolute.max():.3g} NkT."]


def _cost_lines(cost, total) -> list[str]:
    from hydrogel_dolfinx.plots.curves import fraction_label

    return ["", "Compute time per run (s, equilibria + μ, every segment of a resumed run): "
                + ", ".join(f"{fraction_label(m)} seed {s}: {c:.0f}" for m, s, c in cost)
                + f"; total {total:.0f} s = {total / 3600:.2f} h of one process."]


def _newton_lines(data: dict) -> list[str]:
    """Newton iterations per accepted state (all, and above Π = 3) and rejected steps, per
    NΩ; runs collected before these were recorded give none."""
    rows = []
    for text in data["n_omegas"]:
        group = [r for r in data["runs"].values() if r["n_omega_text"] == text]
        its = [np.array([harness.num(v) for v in r["columns"].get("snes_iterations", [])])
               for r in group]
        P = [np.array([harness.num(v) for v in r["columns"]["pressure"]]) for r in group]
        if not group or any(i.size == 0 for i in its) or any(
                r.get("rejected_steps") is None for r in group):
            continue
        its_all, P_all = np.concatenate(its), np.concatenate(P)
        high = P_all >= 3.0
        wall = sum(r.get("run_wall_s") or np.nan for r in group)
        states = sum(np.nansum([harness.num(v) for v in r["columns"]["wall_s"]])
                     for r in group)
        shear = sum(np.nansum([harness.num(v) for v in r["columns"]["shear_wall_s"]])
                    for r in group)
        rows.append([text, len(group), its_all.size, f"{its_all.mean():.1f}",
                     f"{its_all[high].mean():.1f}" if high.any() else "–",
                     sum(r["rejected_steps"] for r in group),
                     sum(r["rejected_iterations"] for r in group),
                     f"{wall:.0f}", f"{states:.0f}", f"{shear:.0f}",
                     f"{wall - states - shear:.0f}",
                     ", ".join(sorted({f"{r['surface_spacing']:.4g}" for r in group})),
                     ", ".join(sorted({str(r["dofs"]) for r in group}))])
    if not rows:
        return []
    return ["", "Newton iterations per accepted state, the rejected steps (their "
                "iterations are in no state's row), and where the runs' wall time went: the "
                "accepted states' equilibria, their μ, and the rest (rejected steps, "
                "relaxations after a rearrangement, mesh and rigid-disk stage):", "",
            *harness.table(["NΩ", "runs", "states", "iterations / state",
                            "iterations / state, Π ≥ 3", "rejected steps",
                            "their iterations", "runs' wall (s)", "equilibria (s)", "μ (s)",
                            "the rest (s)", "h", "dofs"], rows)]


def _invocation_lines(data: dict) -> list[str]:
    """Wall time of each invocation of the ensemble command (the measurement itself)."""
    calls = data.get("invocations", [])
    if not calls:
        return []
    parts = [f"{c['wall_s']:.0f} s on {c['ranks']} rank(s)"
             + (f" (seeds {c['seeds']}, NΩ = {c['n_omega']})" if "seeds" in c else "") + ", "
             f"{'its members new' if c['fresh'] else 'resuming'} "
             f"({harness.machine_line(c['machine'])})" for c in calls]
    total = sum(c["wall_s"] for c in calls)
    return ["", "Wall time of the ensemble command (one member per rank): "
                + "; then ".join(parts)
                + (f"; {total:.0f} s = {total / 60:.1f} min in all." if len(calls) > 1
                   else f" = {total / 60:.1f} min.")]


def statistics(data: dict, runs: dict, width: float = 1.0) -> list[str]:
    """The report's lines from the runs by NΩ (:func:`_as_runs`)."""
    from hydrogel_dolfinx.analysis.statistics import bin_by_pressure

    top = data["target"]
    edges = np.arange(0.0, top + width, width)
    binned = bin_by_pressure([r for group in runs.values() for _, r in group], edges)
    by_material: dict[float, dict[float, dict]] = {}
    for b in binned:
        by_material.setdefault(b["n_omega"], {})[b["pressure_lo"]] = b
    rows = []
    for group in runs.values():
        if group:
            n_omega = float(group[0][1]["config"]["n_omega"])
            bins = [by_material[n_omega][lo] for lo in sorted(by_material[n_omega])]
            rows.append(_material_row(group, bins, top))
    seeds = ", ".join(map(str, data["seeds"]))
    missing = data.get("not_run", [])
    return [f"N = {data['n'] ** 2}, seeds {seeds}, runs in `{data['runs_in']}`; Π bins of "
            f"{width:g} NkT; μ by the strain step at tangent states; machine "
            f"{data['machine']['node']}."
            + (f" Not run (not started when the ensemble command ended): "
               f"{', '.join(missing)}." if missing else ""), "",
            *harness.table(["NΩ", "runs", "reached Π = 10", "stopped (Π)", "states used",
                            "excluded", "μ, Π < 1", "μ at the 3 lowest-Π states",
                            "largest binned μ", "largest state μ", "dips > 2 s.e.",
                            "smaller dips"], rows),
            *_collapse(runs, by_material, edges, top), *_stress_and_cost(runs),
            *_newton_lines(data), *_invocation_lines(data)]


def options(p) -> None:
    p.add_argument("--n", type=int, default=6)
    p.add_argument("--seeds", default="1-5")
    p.add_argument("--n-omega", default="1/20,1/133,1/754")
    p.add_argument("--ranks", type=int, default=2, help="mpiexec -n: one member per rank")
    p.add_argument("--runs", type=Path, default=None,
                   help="read an ensemble already computed there instead of compressing one")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
