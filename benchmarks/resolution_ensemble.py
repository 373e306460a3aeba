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
    python benchmarks/resolution_ensemble.py --report-only

Raw results: ``benchmarks/data/resolution_ensemble.json`` (per run: status, dofs, wall time and
the window means of μ with their state counts), gathered from every run on disk after the
compressions; the report is made from it alone.
"""

from __future__ import annotations

import harness
import numpy as np

NAME = "resolution_ensemble"
OUT = harness.OUTPUT / NAME
RUNS = harness.OUTPUT / "resolution" / "runs"
SOURCES = harness.OUTPUT / "fixed_packing" / "sources"
N_SIDE, N_OMEGA, TARGET = 4, "1/133", 6.5
MESHES = {"h0.10": 0.10, "h0.07": 0.07, "h0.035": 0.035}  # compressed here; h0.05: reference
NAMES = (*MESHES, "h0.05")
WINDOWS = ((1.0, 3.0), (4.0, 6.0))  # Π windows (NkT) of the averages


def run_path(name: str, seed: int):
    return SOURCES / f"h0.05_seed{seed}" if name == "h0.05" else RUNS / f"{name}_seed{seed}"


def window(lo: float, hi: float) -> str:
    return f"{lo:g}–{hi:g}"


def compress_all(seeds, meshes, workers: int) -> None:
    """The runs of ``meshes`` (the h = 0.05 ones: ``fixed_packing.py --seeds ...``)."""
    from concurrent.futures import ThreadPoolExecutor

    from hydrogel_dolfinx.protocols.ensemble import launch

    jobs = [(name, seed) for name in meshes for seed in seeds]
    with ThreadPoolExecutor(workers) as pool:
        paths = list(pool.map(lambda j: launch(
            RUNS, N_SIDE, N_OMEGA, j[1], TARGET, name=f"{j[0]}_seed{j[1]}",
            extra=["--surface-spacing", str(MESHES[j[0]]), "--contact-range", "6",
                   "--snapshots", ""]), jobs))
    harness.check_runs(paths)


def window_means(path) -> dict:
    """Mean μ (linear response) over the tangent states with Π in each window, with the
    state count; the dofs and wall time of the run."""
    from hydrogel_dolfinx.analysis.statistics import load_run

    run = load_run(path)
    c = run["columns"]
    out = {"status": run["status"], "dofs": run["info"].get("mesh", {}).get("dofs"),
           "wall_s": run["info"].get("wall_s"), "windows": {}}
    ok = harness.tangent(c["mu_linear"], c["mu_step"])
    for lo, hi in WINDOWS:
        sel = (c["pressure"] >= lo) & (c["pressure"] <= hi) & ok
        out["windows"][window(lo, hi)] = [float(c["mu_linear"][sel].mean()) if sel.any()
                                          else None, int(sel.sum())]
    return out


def run(args) -> None:
    from hydrogel_dolfinx.cli import parse_seeds

    seeds = parse_seeds(args.seeds)
    meshes = [m for m in args.meshes.split(",") if m]
    unknown = sorted(set(meshes) - set(MESHES))
    if unknown:
        raise harness.HarnessError(f"--meshes: unknown {unknown}; choose from {list(MESHES)}")
    compress_all(seeds, meshes, args.workers)
    old = harness.read_data(NAME, required=False) or {}
    runs = dict(old.get("runs", {}))
    for name in NAMES:
        for seed in seeds:
            if (run_path(name, seed) / "compression.csv").exists():
                runs[f"{name}_seed{seed}"] = {"mesh": name, "seed": seed,
                                              **window_means(run_path(name, seed))}
    harness.write_data(NAME, {"runs": runs})


def _means(runs: dict, name: str, key: str) -> dict:
    """{seed: window mean} of mesh ``name``."""
    return {r["seed"]: r["windows"][key][0] for r in runs.values() if r["mesh"] == name}


def _window_row(runs: dict, name: str, key: str) -> list | None:
    group = [r["windows"][key] for r in runs.values() if r["mesh"] == name]
    mus = np.array([harness.num(m) for m, _ in group if m is not None])
    counts = [c for m, c in group if m is not None]
    if not mus.size:
        return None
    ratios = (harness.paired_ratios(_means(runs, name, key), _means(runs, "h0.05", key))
              if name != "h0.05" else mus[:0])
    spread = f"{100 * mus.std(ddof=1) / mus.mean():.1f} %" if mus.size > 1 else ""
    if ratios.size > 1:
        err = (f"{100 * ratios.mean():+.1f} ± "
               f"{100 * ratios.std(ddof=1) / np.sqrt(ratios.size):.1f} % ({ratios.size})")
        worst = f"{100 * np.abs(ratios).max():.1f} %"
    else:
        err, worst = "reference" if name == "h0.05" else "", ""
    return [name, key, mus.size, f"{np.mean(counts):.1f}", f"{mus.mean():.4f}", spread, err,
            worst]


def report(args) -> list:
    data = harness.read_data(NAME)
    runs = data["runs"]
    seeds = sorted({r["seed"] for r in runs.values()})
    rows = [r for name in NAMES for lo, hi in WINDOWS
            if (r := _window_row(runs, name, window(lo, hi))) is not None]
    totals = []
    for name in NAMES:
        group = [r for r in runs.values() if r["mesh"] == name]
        if group:
            done = sum(r["status"] == "completed" for r in group)
            totals.append([name, len(group), done, group[0]["dofs"],
                           f"{np.nanmean([harness.num(r['wall_s']) for r in group]):.0f}"])
    lines = [f"N = {N_SIDE ** 2}, NΩ = {N_OMEGA}, R = 6h, seeds {seeds[0]}–{seeds[-1]}; "
             f"machine {data['machine']['node']}. μ: linear response, mean over the states in "
             "the Π window; ratio: against h = 0.05, same seed.", "",
             *harness.table(["mesh", "Π window", "seeds", "states/run", "μ mean over seeds",
                             "spread between seeds (s.d.)", "ratio − 1, mean ± s.e.",
                             "largest |ratio − 1|"], rows), "",
             *harness.table(["mesh", "runs", "completed", "dofs", "wall per run (s), mean"],
                            totals), "",
             "Wall times: runs shared the two cores with other jobs (upper bounds); h = 0.05 "
             "includes μ by both routes at every state, as do the others."]
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force), figure(runs)]


def figure(runs: dict):
    """Per-seed ratio − 1 (points) and the mean ± 2 s.e. (bar) per mesh and Π window, with
    the ±2 % band."""
    fig = harness.figure(figsize=(6.4, 3.8), layout="constrained")
    ax = fig.subplots()
    ax.axhspan(-2, 2, color="0.9", label="±2 %")
    ticks = []
    for k, (name, (lo, hi)) in enumerate((n, w) for n in MESHES for w in WINDOWS):
        key = window(lo, hi)
        r = 100 * harness.paired_ratios(_means(runs, name, key), _means(runs, "h0.05", key))
        ticks.append(f"h = {MESHES[name]:g}\nΠ {key}")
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
    return harness.save_figure(fig, OUT / f"{NAME}.png", dpi=120)


def options(p) -> None:
    p.add_argument("--seeds", default="1-12", help="range a-b or comma list")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--meshes", default=",".join(MESHES),
                   help="which to compress (the data gather every run on disk)")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
