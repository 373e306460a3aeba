"""Error of the ensemble μ(Π) against the mesh: independent compressions, paired by seed.

``fixed_packing.py`` holds one packing fixed and carries it to each mesh; ``resolution.py``
compresses two packings on each mesh. The quantity a user computes is neither: it is μ(Π)
averaged over packings, each compressed on its own mesh, so each mesh's packings also
differ in structure. Here every seed is compressed on each mesh (N = 16, NΩ = 1/133,
R = 6h), μ (linear response, tangent states only) is averaged over each run's states in a
window of Π, and the windows of one seed are compared across meshes:

* per seed, the ratio of a mesh's window mean to the h = 0.05 one (paired: same seed, same
  start, so the packing-to-packing spread largely cancels);
* over seeds, the mean ratio − 1 with its standard error: the mesh's bias of the ensemble
  μ(Π), which decides whether a resolution gives μ "within 2 %";
* beside it, the spread of μ between seeds at one mesh, the scatter a user's ensemble
  average has to beat anyway.

Runs: h = 0.1 and 0.07 as in ``resolution.py`` (same folder and options, so its seeds 1
and 2 are reused), h = 0.035 the same way (finer than the reference: it shows which way
h = 0.05 itself is off), h = 0.05 from the sources of ``fixed_packing.py`` (same model; its
target Π = 6 instead of 6.5 only moves the last step).

    python benchmarks/resolution_ensemble.py --seeds 1-12 --meshes h0.10,h0.07 [--workers 2]
    python benchmarks/resolution_ensemble.py --seeds 1-3 --meshes h0.035
    python benchmarks/resolution_ensemble.py --seeds 1-12 --report-only
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import argparse
import platform
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from hydrogel_dolfinx.analysis.statistics import load_run, tangent_states
from hydrogel_dolfinx.cli import parse_seeds
from hydrogel_dolfinx.protocols.ensemble import launch

RUNS = Path("benchmarks/output/resolution/runs")
SOURCES = Path("benchmarks/output/fixed_packing/sources")
OUT = Path("benchmarks/output/resolution_ensemble")
N_SIDE, N_OMEGA, TARGET = 4, "1/133", 6.5
MESHES = {"h0.10": 0.10, "h0.07": 0.07, "h0.035": 0.035}  # compressed here; h0.05: reference
WINDOWS = ((1.0, 3.0), (4.0, 6.0))  # Π windows (NkT) of the averages


def run_path(name: str, seed: int) -> Path:
    return SOURCES / f"h0.05_seed{seed}" if name == "h0.05" else RUNS / f"{name}_seed{seed}"


def compress_all(seeds, meshes, workers: int) -> None:
    """The runs of ``meshes`` (the h = 0.05 ones: ``fixed_packing.py --seeds ...``)."""
    jobs = [(name, seed) for name in meshes for seed in seeds]
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(lambda j: launch(
            RUNS, N_SIDE, N_OMEGA, j[1], TARGET, name=f"{j[0]}_seed{j[1]}",
            extra=["--surface-spacing", str(MESHES[j[0]]), "--contact-range", "6",
                   "--snapshots", ""]), jobs))


def window_means(path: Path) -> dict:
    """Mean μ (linear response) over the tangent states (both routes agree, as in the
    ensemble statistics) with Π in each window, with the state count; the dofs and wall
    time of the run."""
    run = load_run(path)
    c = run["columns"]
    out = {"status": run["status"], "dofs": run["info"].get("mesh", {}).get("dofs"),
           "wall_s": run["info"].get("wall_s", np.nan)}
    for lo, hi in WINDOWS:
        sel = (c["pressure"] >= lo) & (c["pressure"] <= hi) & tangent_states(c)
        out[(lo, hi)] = (float(c["mu_linear"][sel].mean()) if sel.any() else np.nan,
                         int(sel.sum()))
    return out


def paired_ratios(table: dict, name: str, window, seeds) -> np.ndarray:
    """Window mean of ``name`` over that of h = 0.05, minus 1, for each seed that has both."""
    r = [table[(name, s)][window][0] / table[("h0.05", s)][window][0] - 1.0
         for s in seeds if (name, s) in table and ("h0.05", s) in table]
    r = np.array(r, dtype=float)
    return r[np.isfinite(r)]


def report(seeds) -> str:
    names = (*MESHES, "h0.05")
    table = {(n, s): window_means(run_path(n, s)) for n in names for s in seeds
             if (run_path(n, s) / "compression.csv").exists()}
    lines = [f"N = {N_SIDE ** 2}, NΩ = {N_OMEGA}, R = 6h, seeds {seeds[0]}–{seeds[-1]}; "
             f"machine {platform.node()}. μ: linear response, mean over the states in the "
             "Π window; ratio: against h = 0.05, same seed.", "",
             "| mesh | Π window | seeds | states/run | μ mean over seeds | spread between "
             "seeds (s.d.) | ratio − 1, mean ± s.e. | largest |ratio − 1| |",
             "|---|---|---|---|---|---|---|---|"]
    for name in names:
        for window in WINDOWS:
            runs = [table[(name, s)][window] for s in seeds if (name, s) in table]
            mus = np.array([m for m, _ in runs if np.isfinite(m)])
            counts = [c for m, c in runs if np.isfinite(m)]
            if not mus.size:
                continue
            ratios = paired_ratios(table, name, window, seeds) if name != "h0.05" else mus[:0]
            spread = f"{100 * mus.std(ddof=1) / mus.mean():.1f} %" if mus.size > 1 else ""
            if ratios.size > 1:
                err = (f"{100 * ratios.mean():+.1f} ± "
                       f"{100 * ratios.std(ddof=1) / np.sqrt(ratios.size):.1f} % "
                       f"({ratios.size})")
                worst = f"{100 * np.abs(ratios).max():.1f} %"
            else:
                err, worst = "reference" if name == "h0.05" else "", ""
            lines.append(f"| {name} | {window[0]:g}–{window[1]:g} | {mus.size} | "
                         f"{np.mean(counts):.1f} | {mus.mean():.4f} | {spread} | {err} | "
                         f"{worst} |")
    figure(table, seeds)
    lines += ["", "| mesh | runs | completed | dofs | wall per run (s), mean |",
              "|---|---|---|---|---|"]
    for name in names:
        runs = [table[(name, s)] for s in seeds if (name, s) in table]
        if runs:
            done = sum(r["status"] == "completed" for r in runs)
            lines.append(f"| {name} | {len(runs)} | {done} | {runs[0]['dofs']} | "
                         f"{np.nanmean([r['wall_s'] for r in runs]):.0f} |")
    lines += ["", "Wall times: runs shared the two cores with other jobs (upper bounds); "
              "h = 0.05 includes μ by both routes at every state, as do the others."]
    OUT.mkdir(parents=True, exist_ok=True)
    text = "\n".join(lines) + "\n"
    (OUT / "resolution_ensemble.md").write_text(text)
    return text


def figure(table: dict, seeds) -> Path:
    """Per-seed ratio − 1 (points) and the mean ± 2 s.e. (bar) per mesh and Π window, with
    the ±2 % band."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.8), layout="constrained")
    ax = fig.subplots()
    ax.axhspan(-2, 2, color="0.9", label="±2 %")
    ticks = []
    for k, (name, window) in enumerate((n, w) for n in MESHES for w in WINDOWS):
        r = 100 * paired_ratios(table, name, window, seeds)
        ticks.append(f"h = {MESHES[name]:g}\nΠ {window[0]:g}–{window[1]:g}")
        if r.size == 0:
            continue
        ax.plot(np.full(r.size, k) + np.linspace(-0.15, 0.15, r.size), r, "o", ms=3.5,
                color=f"C{list(MESHES).index(name)}", alpha=0.7)
        if r.size > 1:
            se = r.std(ddof=1) / np.sqrt(r.size)
            ax.errorbar(k + 0.3, r.mean(), yerr=2 * se, fmt="s", color="k", capsize=3)
    ax.axhline(0.0, color="k", linewidth=0.7)
    ax.set_xticks(range(len(ticks)), ticks, fontsize="small")
    ax.set_ylabel("μ(h) / μ(h = 0.05) − 1  (%), per seed")
    ax.set_title("points: seeds; squares: mean ± 2 s.e.", fontsize="small")
    ax.legend(frameon=False, fontsize="small", loc="upper right")
    FigureCanvasAgg(fig)
    path = OUT / "resolution_ensemble.png"
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", default="1-12", help="range a-b or comma list")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--meshes", default=",".join(MESHES),
                   help="which to compress (the report shows every run on disk)")
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args(argv)
    seeds = parse_seeds(a.seeds)
    if not a.report_only:
        meshes = [m for m in a.meshes.split(",") if m]
        unknown = sorted(set(meshes) - set(MESHES))
        if unknown:
            raise SystemExit(f"--meshes: unknown {unknown}; choose from {list(MESHES)}")
        compress_all(seeds, meshes, a.workers)
    print(report(seeds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
