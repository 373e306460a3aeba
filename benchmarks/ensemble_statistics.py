"""The numbers behind the μ(Π) figure of an ensemble: collapse, monotonicity, residual shear
stress, cost.

Reads the runs that ``hydrogel-dolfinx ensemble`` left in ``--out`` (nothing is recomputed)
and writes ``benchmarks/output/ensemble_statistics/ensemble_N<N>.md``:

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

    python benchmarks/ensemble_statistics.py --n 6 --seeds 1-5 --out results/ens36
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import argparse
from pathlib import Path

import numpy as np

from hydrogel_dolfinx.analysis.statistics import bin_by_pressure, load_run, tangent_states
from hydrogel_dolfinx.cli import parse_seeds
from hydrogel_dolfinx.plots.curves import fraction_label
from hydrogel_dolfinx.protocols.ensemble import run_dir

OUT = Path("benchmarks/output/ensemble_statistics")


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def statistics(out: Path, n: int, seeds, n_omegas, width: float = 1.0,
               top: float = 10.0) -> list[str]:
    runs = {t: [] for t in n_omegas}
    for t in n_omegas:
        for s in seeds:
            path = run_dir(out, n, t, s)
            if (path / "compression.csv").exists():
                runs[t].append((s, load_run(path)))
    edges = np.arange(0.0, top + width, width)
    binned = bin_by_pressure([r for group in runs.values() for _, r in group], edges)
    by_material: dict[float, dict[float, dict]] = {}
    for b in binned:
        by_material.setdefault(b["n_omega"], {})[b["pressure_lo"]] = b

    lines = [f"N = {n * n}, seeds {', '.join(map(str, seeds))}, runs in `{out}`; Π bins of "
             f"{width:g} NkT; μ by the strain step at tangent states.", "",
             "| NΩ | runs | reached Π = 10 | stopped (Π) | states used | excluded | μ, Π < 1 | "
             "μ at the 3 lowest-Π states | largest binned μ | largest state μ | dips > 2 s.e. "
             "| smaller dips |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for group in runs.values():
        if not group:
            continue
        n_omega = float(group[0][1]["config"]["n_omega"])
        reached = [s for s, r in group if np.nanmax(r["columns"]["pressure"]) >= top - 1e-9]
        stopped = [f"seed {s}: {np.nanmax(r['columns']['pressure']):.2f}" for s, r in group
                   if s not in reached]
        P = np.concatenate([r["columns"]["pressure"] for _, r in group])
        mu = np.concatenate([r["columns"]["mu_step"] for _, r in group])
        ok = np.concatenate([tangent_states(r["columns"]) for _, r in group])
        bins = [by_material[n_omega][lo] for lo in sorted(by_material[n_omega])]
        means = [b for b in bins if b["count"] > 1]
        dips = small = 0
        for prev, cur in zip(means[:-1], means[1:], strict=True):
            if cur["mean"] < prev["mean"]:
                if prev["mean"] - cur["mean"] > 2 * np.hypot(prev["stderr"], cur["stderr"]):
                    dips += 1
                else:
                    small += 1
        low = np.argsort(np.where(ok, P, np.inf))[:3]
        lines.append(
            f"| {fraction_label(n_omega)} | {len(group)} | {len(reached)} | "
            f"{'; '.join(stopped) or '–'} | {int(ok.sum())} | "
            f"{int(sum(b['excluded'] for b in bins))} | {bins[0]['mean']:.3f} | "
            f"{', '.join(f'{mu[i]:.3f} (Π = {P[i]:.3f})' for i in low)} | "
            f"{max(b['mean'] for b in means):.3f} | {np.nanmax(np.where(ok, mu, np.nan)):.3f} | "
            f"{dips} | {small} |")

    lines += ["", "Collapse over NΩ, (max − min)/mean of the NΩ means per bin:", "",
              "| Π bin | " + " | ".join(f"μ, NΩ = {t}" for t in runs) + " | spread |",
              "|---|" + "---|" * len(runs) + "---|"]
    spreads = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        row = [by_material[m].get(lo) for m in sorted(by_material, reverse=True)]
        values = [b["mean"] for b in row if b is not None and b["count"] > 0]
        cells = [f"{b['mean']:.3f} ± {b['stderr']:.3f} ({b['count']})"
                 if b is not None and b["count"] > 1 else "–" for b in row]
        spread = np.nan
        if lo >= 1.0 and len(values) == len(by_material):
            spread = (max(values) - min(values)) / np.mean(values)
            spreads.append(spread)
        lines.append(f"| {lo:g}–{hi:g} | " + " | ".join(cells) + " | "
                     + (_pct(spread) if np.isfinite(spread) else "–") + " |")
    if spreads:
        lines += ["", f"Spread over Π = 1–{top:g}: median {_pct(np.median(spreads))}, "
                      f"largest {_pct(np.max(spreads))}."]

    ratios, absolute, cost = [], [], []
    for group in runs.values():
        for s, r in group:
            c = r["columns"]
            sel = c["pressure"] >= 0.5
            sigma_s = 0.5 * (c["sigma_xx"] - c["sigma_yy"])
            ratios.append(sigma_s[sel] / c["pressure"][sel])
            absolute.append(np.abs(sigma_s[sel]))
            shear = np.nan_to_num(c.get("shear_wall_s", np.zeros_like(c["wall_s"])))
            cost.append((r["config"]["n_omega"], s, float(np.nansum(c["wall_s"]) + shear.sum())))
    ratios, absolute = np.concatenate(ratios), np.concatenate(absolute)
    lines += ["", f"Residual shear stress at {ratios.size} states with Π ≥ 0.5 NkT: σ_s/Π mean "
                  f"{ratios.mean():.2e}, standard deviation {ratios.std(ddof=1):.2e}; |σ_s/Π| "
                  f"median {_pct(np.median(np.abs(ratios)))}, 90th percentile "
                  f"{_pct(np.quantile(np.abs(ratios), 0.9))}, largest "
                  f"{_pct(np.abs(ratios).max())}; |σ_s| median {np.median(absolute):.3g} NkT, "
                  f"largest {absolute.max():.3g} NkT."]
    total = sum(c for *_, c in cost)
    lines += ["", "Compute time per run (s, equilibria + μ, every segment of a resumed run): "
              + ", ".join(f"{fraction_label(m)} seed {s}: {c:.0f}" for m, s, c in cost)
              + f"; total {total:.0f} s = {total / 3600:.2f} h of one process."]
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=6)
    p.add_argument("--seeds", default="1-5")
    p.add_argument("--n-omega", default="1/20,1/133,1/754")
    p.add_argument("--out", type=Path, default=Path("results/ens36"))
    a = p.parse_args(argv)
    lines = statistics(a.out, a.n, parse_seeds(a.seeds), a.n_omega.split(","))
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"ensemble_N{a.n * a.n}.md"
    path.write_text("\n".join(lines) + "\n")
    print(path.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
