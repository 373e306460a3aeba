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
* compute time: per run, the sum over its states of equilibrium and μ time (a resumed run
  counts every segment), and the ensemble total.

    python benchmarks/ensemble_statistics.py [--n 6 --seeds 1-5] [--runs results/ens36]
    python benchmarks/ensemble_statistics.py --report-only
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np

NAME = "ensemble_statistics"
OUT = harness.OUTPUT / NAME
COLUMNS = ("pressure", "mu_step", "mu_linear", "sigma_xx", "sigma_yy", "wall_s", "shear_wall_s")
TARGET = 10.0


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def run(args) -> None:
    from hydrogel_dolfinx.analysis.statistics import load_run
    from hydrogel_dolfinx.cli import parse_seeds
    from hydrogel_dolfinx.protocols.ensemble import launch_all, run_dir

    seeds, n_omegas = parse_seeds(args.seeds), args.n_omega.split(",")
    jobs = [(args.n, t, s) for s in seeds for t in n_omegas]  # seed-major, as the CLI's
    out = args.runs or OUT / "runs"
    if args.runs is None:
        harness.check_runs(launch_all(out, jobs, TARGET, workers=args.workers,
                                      extra=["--snapshots", "1.5,1.9,2.1"]))
    runs = {}
    for job in jobs:
        path = run_dir(out, *job)
        if not (path / "compression.csv").exists():
            raise harness.HarnessError(f"{harness.relative(path)}: no compression table")
        r = load_run(path)
        runs[path.name] = {"n_omega_text": job[1], "n_omega": float(r["config"]["n_omega"]),
                           "seed": job[2], "status": r["status"],
                           "columns": {k: r["columns"].get(k, np.full(r["columns"][
                               "pressure"].shape, np.nan)) for k in COLUMNS}}
    harness.write_data(NAME, {"n": args.n, "seeds": seeds, "n_omegas": n_omegas,
                              "runs_in": harness.relative(Path(out)), "target": TARGET,
                              "runs": runs})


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
    lines = statistics(data, _as_runs(data))
    return [harness.write_report(OUT / f"ensemble_N{data['n'] ** 2}.md", lines, args.force)]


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
        values = [b["mean"] for b in row if b is not None and b["count"] > 0]
        spread = np.nan
        if lo >= 1.0 and len(values) == len(by_material):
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
    from hydrogel_dolfinx.plots.curves import fraction_label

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
    return ["", f"Residual shear stress at {ratios.size} states with Π ≥ 0.5 NkT: σ_s/Π mean "
                f"{ratios.mean():.2e}, standard deviation {ratios.std(ddof=1):.2e}; |σ_s/Π| "
                f"median {_pct(np.median(np.abs(ratios)))}, 90th percentile "
                f"{_pct(np.quantile(np.abs(ratios), 0.9))}, largest "
                f"{_pct(np.abs(ratios).max())}; |σ_s| median {np.median(absolute):.3g} NkT, "
                f"largest {absolute.max():.3g} NkT.",
            "", "Compute time per run (s, equilibria + μ, every segment of a resumed run): "
                + ", ".join(f"{fraction_label(m)} seed {s}: {c:.0f}" for m, s, c in cost)
                + f"; total {total:.0f} s = {total / 3600:.2f} h of one process."]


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
    return [f"N = {data['n'] ** 2}, seeds {seeds}, runs in `{data['runs_in']}`; Π bins of "
            f"{width:g} NkT; μ by the strain step at tangent states; machine "
            f"{data['machine']['node']}.", "",
            *harness.table(["NΩ", "runs", "reached Π = 10", "stopped (Π)", "states used",
                            "excluded", "μ, Π < 1", "μ at the 3 lowest-Π states",
                            "largest binned μ", "largest state μ", "dips > 2 s.e.",
                            "smaller dips"], rows),
            *_collapse(runs, by_material, edges, top), *_stress_and_cost(runs)]


def options(p) -> None:
    p.add_argument("--n", type=int, default=6)
    p.add_argument("--seeds", default="1-5")
    p.add_argument("--n-omega", default="1/20,1/133,1/754")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--runs", type=Path, default=None,
                   help="read an ensemble already computed there instead of compressing one")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
