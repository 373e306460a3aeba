"""The paper's contact settings: where does μ ≈ 0.8 NkT come from?

The paper's node-pair law has R ≈ 6 × the dry surface spacing, V0 = NkT, a = 12, on
constant-strain triangles; it states neither the spacing nor the units of V0. 16 particles
(n = 4), NΩ = 1/133 and 1/20, the same seeds for every variant, on a **uniform** P1 mesh
(interior spacing = surface spacing h), compressed from free swelling to Π = 10 NkT with μ at
every state (ΔΠ ≤ 1 per step):

* R = 6h for h = 0.2, 0.15, 0.1 (``r6h_h*``). Where the package refuses a spacing (the
  cut-off 1.5 R would exceed half the swollen small radius, so the skin would fill the
  particle) the refusal is recorded as the result;
* at h = 0.1, R = 0.6 (= 6h): V0 = {0.1, 10, 100} × NkT h² (``v0x*``; × 1 is ``r6h_h0.1``);
  V0 × 100 = 1 NkT in dry-radius units is the literal reading of the paper's "V0 = NkT".

Confirmed on 36 particles (n = 6, ``--confirm``) where μ ≈ 0.8 appears: V0 = 0.1 NkT h²,
NΩ = 1/133, seed 1.

Per variant and NΩ: μ(Π) in 1-NkT bins over the tangent states (mean ± s.e. over the states
of all seeds), the skin fraction and φ at Π = 10, how far the runs got, Newton iterations per
step and wall time; slip A, facet strain B and Delaunay spread on the snapshots at φ = 1.5,
1.9, 2.1 (one shear step each, tangent states). The package defaults (graded mesh, h = 0.07,
R = 0.6, V0 = NkT h²) are the node-pair rows of ``contact_models``.

    python benchmarks/paper_settings.py [--seeds 1-3] [--workers 2] [--only NAME,...]
    python benchmarks/paper_settings.py --confirm [--collect-only]
    python benchmarks/paper_settings.py --report-only

Every run is a ``hydrogel-dolfinx compress`` process in ``output/paper_settings/runs``
(resumable); the raw results are the per-state columns the report uses
(``benchmarks/data/paper_settings.json``).
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np
import runsets

NAME = "paper_settings"
OUT = harness.OUTPUT / NAME
N_SIDE, TARGET, N_OMEGAS = 4, 10.0, ("1/133", "1/20")  # the packings of contact_models


# name: (PackingConfig fields, label); the mesh is uniform (interior spacing = h)
VARIANTS = {
    "r6h_h0.2": ({"surface_spacing": 0.2, "contact_range": 6.0}, "R = 6h, h = 0.2"),
    "r6h_h0.15": ({"surface_spacing": 0.15, "contact_range": 6.0}, "R = 6h, h = 0.15"),
    "r6h_h0.1": ({"surface_spacing": 0.1, "contact_range": 6.0},
                 "R = 6h, h = 0.1 (V0 = NkT h²)"),
    "v0x0.1": ({"surface_spacing": 0.1, "contact_range": 6.0, "contact_strength": 0.1},
               "h = 0.1, V0 = 0.1 NkT h²"),
    "v0x10": ({"surface_spacing": 0.1, "contact_range": 6.0, "contact_strength": 10.0},
              "h = 0.1, V0 = 10 NkT h²"),
    "v0x100": ({"surface_spacing": 0.1, "contact_range": 6.0, "contact_strength": 100.0},
               "h = 0.1, V0 = NkT (100 NkT h²)"),
}


def _fields(variant: str) -> dict:
    f = VARIANTS[variant][0]
    return {**f, "interior_spacing": f["surface_spacing"]}


def _options(variant: str) -> list[str]:
    return [item for k, v in _fields(variant).items()
            for item in (f"--{k.replace('_', '-')}", f"{v:g}")]


EXTRA = ["--max-pressure-step", "1.0", "--snapshots", "1.5,1.9,2.1"]
COLUMNS = ("phi", "pressure", "pressure_monolith", "mu_linear", "mu_step", "skin_fraction",
           "snes_iterations", "wall_s")


CONFIRM = (("v0x0.1", "1/133", 1),)  # on 36 particles: where μ ≈ 0.8 appears


def _run_name(variant: str, n_omega: str, seed: int, n_side: int = N_SIDE) -> str:
    prefix = "" if n_side == N_SIDE else f"n{n_side}_"
    return f"{prefix}{variant}_nomega{n_omega.replace('/', '_')}_seed{seed}"


def _refusal(variant: str, n_omega: str) -> str | None:
    """The package's parameter error for this variant, or None if it is admitted."""
    from hydrogel_dolfinx.cli import parse_fraction
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.parameters import ParameterError

    try:
        PackingConfig(n=N_SIDE, n_omega=parse_fraction(n_omega), **_fields(variant))
    except ParameterError as err:
        return str(err)
    return None


def run(args) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from hydrogel_dolfinx.cli import parse_seeds
    from hydrogel_dolfinx.protocols.ensemble import launch

    seeds = parse_seeds(args.seeds)
    names = args.only.split(",") if args.only else list(VARIANTS)
    data = harness.read_data(NAME, required=False) or {"runs": {}, "refused": {}}
    admitted = []
    for v in names:
        for w in N_OMEGAS:
            why = _refusal(v, w)
            if why is None:
                admitted.append((v, w))
            else:
                data["refused"][f"{v} {w}"] = why
                print(f"{v}, NΩ = {w}: refused ({why})", flush=True)
    jobs = [(v, w, s, N_SIDE) for s in seeds for v, w in admitted]
    if args.confirm:
        jobs = [(v, w, s, 6) for v, w, s in CONFIRM]

    def one(job):
        variant, n_omega, seed, n_side = job
        name = _run_name(variant, n_omega, seed, n_side)
        if args.collect_only:
            return OUT / "runs" / name
        path = launch(OUT / "runs", n_side, n_omega, seed, TARGET, name=name,
                      extra=[*_options(variant), *EXTRA])
        print(f"{path.name}: done", flush=True)
        return path

    with ThreadPoolExecutor(args.workers) as pool:
        paths = list(pool.map(one, jobs))
    if args.collect_only:  # what exists, as far as it got (an unfinished run says so)
        jobs, paths = zip(*[(j, p) for j, p in zip(jobs, paths, strict=True)
                            if (p / "run.json").exists()], strict=True)
    harness.check_runs(paths)
    for (variant, n_omega, seed, n_side), path in zip(jobs, paths, strict=True):
        data["runs"][path.name] = runsets.collect(path, COLUMNS, variant=variant,
                                                  n_omega=n_omega, seed=seed,
                                                  n_particles=n_side**2)
    harness.write_data(NAME, data)
    runsets.add_facet_summaries(NAME, data, paths)


# -- the report ------------------------------------------------------------------------------
def _groups(data: dict, n_particles: int = N_SIDE**2) -> dict:
    groups: dict = {}
    for r in data["runs"].values():
        if r.get("n_particles", N_SIDE**2) == n_particles:
            groups.setdefault((r["variant"], r["n_omega"]), []).append(r)
    return dict(sorted(groups.items(), key=lambda kv: (list(VARIANTS).index(kv[0][0]),
                                                        N_OMEGAS.index(kv[0][1]))))


def _plateau(runs: list[dict], lo: float = 3.0, hi: float = 10.0) -> str:
    """μ over the tangent states with lo ≤ Π ≤ hi: mean ± s.e. (states)."""
    P, mu = runsets.states(runs, "mu_linear")
    v = mu[(P >= lo) & (P <= hi)]
    if v.size < 2:
        return "—"
    return f"{v.mean():.3f} ± {v.std(ddof=1) / np.sqrt(v.size):.3f} ({v.size})"


def _reached(runs: list[dict]) -> str:
    tops = [max(r["columns"]["pressure"]) for r in runsets.with_rows(runs)]
    done = sum(r["status"] == "completed" for r in runs)
    return f"{done} of {len(runs)} (max Π {', '.join(f'{t:.1f}' for t in tops)})"


def _summary_rows(groups: dict) -> list[list]:
    rows = []
    for (variant, n_omega), runs in groups.items():
        its, wall = runsets.cost(runs)
        rows.append([VARIANTS[variant][1], n_omega, _reached(runs), _plateau(runs),
                     harness.mean_se([runsets.at_pressure(r, "skin_fraction", TARGET)
                                      for r in runs]),
                     harness.mean_se([runsets.at_pressure(r, "phi", TARGET) for r in runs]),
                     f"{its:.1f}", f"{wall:.0f}"])
    return rows


def _facet_rows(data: dict) -> list[list]:
    per: dict = {}
    for key, f in data.get("facets", {}).items():
        r = data["runs"].get(key.split("/")[0])
        usable = f.get("tangent") and "failed" not in f
        if r is not None and usable and r.get("n_particles", N_SIDE**2) == N_SIDE**2:
            per.setdefault((r["variant"], r["n_omega"]), []).append(f)
    rows = []
    for (variant, n_omega), states in sorted(per.items(), key=lambda kv: (
            list(VARIANTS).index(kv[0][0]), N_OMEGAS.index(kv[0][1]))):
        rows.append([VARIANTS[variant][1], n_omega, len(states),
                     *(harness.mean_se([harness.num(s[k]) for s in states]).rsplit(" (", 1)[0]
                       for k in ("slip_A", "strain_B_vertex", "delaunay_std"))])
    return rows


def _figure(groups: dict, edges, path: Path) -> Path:
    fig = harness.figure(figsize=(10, 4.0))
    axes = fig.subplots(1, 2)
    mid = 0.5 * (edges[:-1] + edges[1:])
    for ax, n_omega in zip(axes, N_OMEGAS, strict=True):
        for (variant, w), runs in groups.items():
            if w != n_omega:
                continue
            b = np.array(runsets.binned(runs, "mu_linear", edges))
            ax.errorbar(mid, b[:, 0], yerr=b[:, 1], marker="o", ms=3,
                        color=f"C{list(VARIANTS).index(variant)}", label=VARIANTS[variant][1])
        ax.axhline(0.8, color="k", ls=":", lw=0.8, label="paper, ≈ 0.8")
        ax.set(xlabel="Π / NkT", ylabel="μ / NkT (tangent states, 1-NkT bins)",
               title=f"NΩ = {n_omega}, 16 particles, uniform mesh")
        ax.legend(fontsize=6)
    fig.tight_layout()
    return harness.save_figure(fig, path)


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    groups = _groups(data)
    edges = np.arange(0.0, TARGET + 1.0, 1.0)
    seeds = sorted({r["seed"] for r in data["runs"].values()})
    lines = [f"N = {N_SIDE**2}, seeds {', '.join(map(str, seeds))}, uniform P1 mesh, "
             f"compressed to Π = {TARGET:g} NkT with μ at every state; machine "
             f"{harness.machines_line(data)}.", ""]
    if data.get("refused"):
        lines += ["### Settings the package refuses", "",
                  *harness.table(["variant, NΩ", "error"],
                                 [[k, f"`{v}`"] for k, v in sorted(data["refused"].items())]),
                  ""]
    header = ["variant", "NΩ", "reached Π = 10", "μ at 3 ≤ Π ≤ 10 (states)",
              "skin fraction at Π = 10", "φ at Π = 10", "Newton its / step", "wall per run (s)"]
    lines += ["### Per variant", "", *harness.table(header, _summary_rows(groups)), ""]
    large = _groups(data, 36)
    if large:
        lines += ["### Confirmed on 36 particles", "",
                  *harness.table(header, _summary_rows(large)), ""]
    for n_omega in N_OMEGAS:
        header, rows = ["Π bin"], [[f"{lo:g}–{hi:g}"] for lo, hi in
                                   zip(edges[:-1], edges[1:], strict=True)]
        for (variant, w), runs in groups.items():
            if w != n_omega:
                continue
            header.append(VARIANTS[variant][1])
            for row, (m, s, n) in zip(rows, runsets.binned(runs, "mu_linear", edges),
                                      strict=True):
                row.append(f"{m:.3f} ± {s:.3f} ({n})" if n > 1 else "—")
        lines += [f"### μ(Π), NΩ = {n_omega}", "", *harness.table(header, rows), ""]
    facet_rows = _facet_rows(data)
    if facet_rows:
        lines += ["### Facet kinematics on the snapshots (φ ≈ 1.5, 1.9, 2.1; tangent states)",
                  "", *harness.table(["variant", "NΩ", "states", "slip A", "facet strain B",
                                      "Delaunay s.d."], facet_rows), ""]
    figure = _figure(groups, edges, harness.output_dir(NAME) / f"{NAME}.png")
    lines += [f"![μ(Π) at the paper's settings]({figure.name})", ""]
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force), figure]


def options(p) -> None:
    p.add_argument("--seeds", default="1-3")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--only", default="", help="comma list of variants (default: all)")
    p.add_argument("--confirm", action="store_true",
                   help="the 36-particle runs of CONFIRM instead of the 16-particle ones")
    p.add_argument("--collect-only", action="store_true",
                   help="launch nothing: collect the runs as far as they got")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
