"""The skin-free limit: the barrier contact as d̂ → 0 and h → 0, beside the node-pair law.

16 particles (n = 4), NΩ = 1/133 and 1/20, the same seeds for every variant, compressed from
free swelling to Π = 10 NkT with μ at every state:

* node pairs (the paper's law, R = 0.6) on the default mesh (h = 0.07);
* the barrier on the default mesh for d̂ = 0.1, 0.03, 0.01 (and 0.003 where it runs);
* the barrier at the smallest d̂ on the finer meshes h = 0.05 and 0.035;
* the smooth barrier (partition of unity over the edges: no discretisation friction) for
  d̂ = 0.1, 0.03, 0.01 (and 0.003) on the default mesh, d̂ = 0.03 on h = 0.05 and 0.035, and
  d̂ = 0.01 on h = 0.05 (is the step in d̂ the same on both meshes?).

Per variant and NΩ: μ(Π) binned in 1-NkT bins over the tangent states (mean ± s.e. over the
states of all seeds), Π(φ) against the monolith, the skin fraction 1 − A_gel/A_cell, the
contact layer's own stress and energy against the network's, Newton iterations per accepted
step and wall time per run. A line through the barrier's bins in d̂ gives a value at d̂ = 0
(weighted least squares over the d̂ that reached the bin): an assumed trend, not a limit.

    python benchmarks/contact_models.py [--seeds 1-6] [--workers 2] [--only NAME,...]
                                        [--n-omega 1/133,...] [--collect-only]
    python benchmarks/contact_models.py --report-only

Every run is a ``hydrogel-dolfinx compress`` process in ``output/contact_models/runs``
(resumable), with 40 Newton iterations per solve phase, the default when the campaign began;
the raw results kept are the per-state columns the report uses
(``benchmarks/data/contact_models.json``).
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np
import runsets

NAME = "contact_models"
OUT = harness.OUTPUT / NAME
N_SIDE = 4
TARGET = 10.0
N_OMEGAS = ("1/133", "1/20")
# name: (extra command-line options, label)
VARIANTS = {
    "node_pair": ([], "node pairs, R = 0.6"),
    "barrier_0.1": (["--contact", "barrier", "--barrier-width", "0.1"], "barrier, d̂ = 0.1"),
    "barrier_0.03": (["--contact", "barrier", "--barrier-width", "0.03"], "barrier, d̂ = 0.03"),
    "barrier_0.01": (["--contact", "barrier", "--barrier-width", "0.01"], "barrier, d̂ = 0.01"),
    "barrier_0.003": (["--contact", "barrier", "--barrier-width", "0.003"],
                      "barrier, d̂ = 0.003"),
    "barrier_0.01_h0.05": (["--contact", "barrier", "--barrier-width", "0.01",
                            "--resolution", "fine"], "barrier, d̂ = 0.01, h = 0.05"),
    "barrier_0.01_h0.035": (["--contact", "barrier", "--barrier-width", "0.01",
                             "--resolution", "accurate"], "barrier, d̂ = 0.01, h = 0.035"),
    "smooth_0.1": (["--contact", "smooth-barrier", "--barrier-width", "0.1"],
                   "smooth barrier, d̂ = 0.1"),
    "smooth_0.03": (["--contact", "smooth-barrier", "--barrier-width", "0.03"],
                    "smooth barrier, d̂ = 0.03"),
    "smooth_0.01": (["--contact", "smooth-barrier", "--barrier-width", "0.01"],
                    "smooth barrier, d̂ = 0.01"),
    "smooth_0.003": (["--contact", "smooth-barrier", "--barrier-width", "0.003"],
                     "smooth barrier, d̂ = 0.003"),
    "smooth_0.03_h0.05": (["--contact", "smooth-barrier", "--barrier-width", "0.03",
                           "--resolution", "fine"], "smooth barrier, d̂ = 0.03, h = 0.05"),
    "smooth_0.03_h0.035": (["--contact", "smooth-barrier", "--barrier-width", "0.03",
                            "--resolution", "accurate"], "smooth barrier, d̂ = 0.03, h = 0.035"),
    # the same law and mesh as smooth_0.01, solved with the definite polish (the plain one
    # stalls at the first state of NΩ = 1/133); reported with smooth_0.01 (POOLED)
    "smooth_0.01_definite": (["--contact", "smooth-barrier", "--barrier-width", "0.01",
                              "--polish", "definite"], "smooth barrier, d̂ = 0.01"),
    # h = 0.035 at NΩ = 1/133 stops near jamming with the plain polish (Π = 0.11, seed 1)
    "smooth_0.03_h0.035_definite": (["--contact", "smooth-barrier", "--barrier-width", "0.03",
                                     "--resolution", "accurate", "--polish", "definite"],
                                    "smooth barrier, d̂ = 0.03, h = 0.035"),
    # d̂ = 0.003 is run with the definite polish only (d̂ = 0.01 already needed it)
    "smooth_0.003_definite": (["--contact", "smooth-barrier", "--barrier-width", "0.003",
                               "--polish", "definite"], "smooth barrier, d̂ = 0.003"),
    # d̂ = 0.01 on the refined mesh: does the d̂ step depend on h (the skin-free estimate
    # assumes it does not)?
    "smooth_0.01_h0.05": (["--contact", "smooth-barrier", "--barrier-width", "0.01",
                           "--resolution", "fine", "--polish", "definite"],
                          "smooth barrier, d̂ = 0.01, h = 0.05"),
    # the definite polish against the plain one, on runs the plain polish completes
    "smooth_0.03_definite": (["--contact", "smooth-barrier", "--barrier-width", "0.03",
                              "--polish", "definite"],
                             "smooth barrier, d̂ = 0.03, definite polish"),
}
# the campaign began when the plain polish was every contact's default: the barrier variants
# without a polish of their own keep it (the barriers' default is now the definite one)
for _options, _ in VARIANTS.values():
    if "--contact" in _options and "--polish" not in _options:
        _options += ["--polish", "plain"]
# the campaign began when 40 Newton iterations per phase was the default: every seed alike
# (benchmarks/newton_budget.py compares 100 on the node-pair runs)
BUDGET = ("--newton-iterations", "40")
POOLED = {"smooth_0.01_definite": "smooth_0.01",  # variant: the variant it is reported with
          "smooth_0.003_definite": "smooth_0.003",
          "smooth_0.03_h0.035_definite": "smooth_0.03_h0.035"}
COLUMNS = ("phi", "pressure", "pressure_monolith", "mu_linear", "mu_step", "skin_fraction",
           "energy_elastic", "energy_contact", "pressure_contact", "snes_iterations",
           "rearrangement", "negative_eigenvalues", "max_stretch_ratio", "wall_s",
           "shear_wall_s", "n_contacts")


def _dhat(name: str) -> float | None:
    return None if name == "node_pair" else float(name.split("_")[1])


def command(variant: str) -> list[str]:
    """The options of a campaign run of ``variant``."""
    return [*VARIANTS[variant][0], *BUDGET, "--snapshots", "1.5,1.9,2.1"]


def _run_name(variant: str, n_omega: str, seed: int) -> str:
    return f"{variant}_nomega{n_omega.replace('/', '_')}_seed{seed}"


def run(args) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from hydrogel_dolfinx.cli import parse_seeds
    from hydrogel_dolfinx.protocols.ensemble import launch

    seeds = parse_seeds(args.seeds)
    names = args.only.split(",") if args.only else list(VARIANTS)
    n_omegas = args.n_omega.split(",") if args.n_omega else list(N_OMEGAS)
    unknown = sorted(set(n_omegas) - set(N_OMEGAS)) + sorted(set(names) - set(VARIANTS))
    if unknown:
        raise harness.HarnessError(f"--n-omega/--only: not in the campaign: {unknown}")
    jobs = [(v, w, s) for s in seeds for w in n_omegas for v in names]

    def one(job):
        variant, n_omega, seed = job
        if args.collect_only:
            return OUT / "runs" / _run_name(variant, n_omega, seed)
        return launch(OUT / "runs", N_SIDE, n_omega, seed, TARGET,
                      name=_run_name(variant, n_omega, seed),
                      extra=command(variant))

    with ThreadPoolExecutor(args.workers) as pool:
        paths = list(pool.map(one, jobs))
    if args.collect_only:  # the runs that ended by themselves (unfinished ones resume later)
        from hydrogel_dolfinx.protocols.ensemble import _finished, _status

        jobs, paths = zip(*[(j, p) for j, p in zip(jobs, paths, strict=True)
                            if _finished(_status(p))], strict=True)
    harness.check_runs(paths)
    data = harness.read_data(NAME, required=False) or {"runs": {}}
    for (variant, n_omega, seed), path in zip(jobs, paths, strict=True):
        data["runs"][path.name] = runsets.collect(path, COLUMNS, variant=variant,
                                                  n_omega=n_omega, seed=seed)
    harness.write_data(NAME, data)
    runsets.add_facet_summaries(NAME, data, paths)


# -- the report ------------------------------------------------------------------------------
def _summary_rows(groups: dict) -> list[list]:
    rows = []
    for (variant, n_omega), runs in groups.items():
        its, steps, walls, dev, share = [], 0, [], [], []
        for r in runsets.with_rows(runs):
            c = runsets.arrays(r)
            its.append(c["snes_iterations"][1:].sum())
            steps += max(c["snes_iterations"].size - 1, 0)
            walls.append(harness.num(r["wall_s"]))
            loaded = c["pressure"] >= 0.5
            dev += list(c["pressure"][loaded] / c["pressure_monolith"][loaded] - 1.0)
            share += list(c["pressure_contact"][loaded] / c["pressure"][loaded])
        done = sum(r["status"] == "completed" for r in runs)
        rows.append([VARIANTS[variant][1], n_omega, f"{done} of {len(runs)}",
                     harness.mean_se([runsets.at_pressure(r, "skin_fraction", TARGET)
                                      for r in runs]),
                     harness.mean_se([runsets.at_pressure(r, "phi", TARGET) for r in runs]),
                     f"{100 * np.mean(dev):+.2f} % (max {100 * np.min(dev):+.2f} %)" if dev
                     else "—",
                     f"{np.nanmax(share):.2e}" if share else "—",
                     f"{np.sum(its) / max(steps, 1):.1f}" if steps else "—",
                     f"{np.mean(walls):.0f}" if walls else "—"])
    return rows


def _family(prefix: str) -> list[str]:
    """The default-mesh variants of one barrier law ("barrier" or "smooth"), by d̂."""
    return [v for v in VARIANTS
            if v.startswith(prefix + "_") and "_h" not in v and "_definite" not in v]


def _extrapolate(groups: dict, n_omega: str, edges, prefix: str) -> list[list]:
    """Per Π bin: one barrier law's μ at each d̂ on the default mesh and the weighted linear
    fit μ(d̂) = μ₀ + c d̂, μ₀ ± its standard error."""
    variants = _family(prefix)
    series = {v: runsets.binned(groups.get((v, n_omega), []), "mu_linear", edges)
              for v in variants}
    rows = []
    for b, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        pts = [(_dhat(v), *series[v][b]) for v in variants if series[v][b][2] > 1]
        cells = [f"{m:.4f} ± {s:.4f}" if n > 1 else "—"
                 for m, s, n in (series[v][b] for v in variants)]
        mu0 = "—"
        if prefix == "smooth":  # converged in d̂ or not: the two smallest d̂ that reached the bin
            if len(pts) >= 2:
                (_, m2, s2, _), (_, m1, s1, _) = pts[-2:]
                mu0 = f"{100 * (m1 / m2 - 1):+.1f} ± {100 * np.hypot(s1, s2) / m2:.1f} %"
        elif len(pts) >= 2:
            d, m, s, _ = (np.array(x, float) for x in zip(*pts, strict=True))
            w = 1.0 / np.maximum(s, 1e-6) ** 2
            A = np.column_stack([np.ones_like(d), d]) * np.sqrt(w)[:, None]
            coef, *_ = np.linalg.lstsq(A, m * np.sqrt(w), rcond=None)
            cov = np.linalg.inv(A.T @ A)
            mu0 = f"{coef[0]:.4f} ± {np.sqrt(cov[0, 0]):.4f}"
        rows.append([f"{lo:g}–{hi:g}", *cells, mu0])
    return rows


def _refined(variant: str) -> str:
    """The default-mesh variant a refined one repeats."""
    return variant.rsplit("_h", 1)[0]


def _completed(runs) -> set[int]:
    """Seeds with a run that reached the target: comparisons between variants pair only those
    (a run that stopped early has no states in the upper bins, and its seed would enter one
    side of a comparison there and not the other)."""
    return {r["seed"] for r in runs if r["status"] == "completed"}


def _mesh_rows(groups: dict, n_omega: str, edges, fine: str) -> list[list]:
    """Per Π bin: μ on the default mesh over the seeds the refined variant ``fine`` completed,
    μ on the refined mesh, their relative difference (± from the two standard errors)."""
    seeds = _completed(groups.get((fine, n_omega), []))
    runs = [r for r in groups.get((fine, n_omega), []) if r["seed"] in seeds]
    coarse = [r for r in groups.get((_refined(fine), n_omega), []) if r["seed"] in seeds]
    a = runsets.binned(coarse, "mu_linear", edges)
    b = runsets.binned(runs, "mu_linear", edges)
    rows = []
    for (lo, hi), (m1, s1, n1), (m2, s2, n2) in zip(zip(edges[:-1], edges[1:], strict=True), a,
                                                    b, strict=True):
        rel = (f"{100 * (m2 / m1 - 1):+.1f} ± {100 * np.hypot(s1, s2) / m1:.1f} %"
               if n1 > 1 and n2 > 1 else "—")
        rows.append([f"{lo:g}–{hi:g}", *(f"{m:.4f} ± {s:.4f} ({n})" if n > 1 else "—"
                                         for m, s, n in ((m1, s1, n1), (m2, s2, n2))), rel])
    return rows


def _mesh_lines(groups: dict, n_omega: str, edges) -> list[str]:
    lines = []
    for fine in (v for v in VARIANTS if "_h" in v):
        if (fine, n_omega) not in groups:
            continue
        seeds = sorted(_completed(groups[(fine, n_omega)]))
        if not seeds:
            continue
        base = VARIANTS[_refined(fine)][1]
        lines += [f"### μ(Π) from h = 0.07 to {VARIANTS[fine][1].rsplit(', ', 1)[-1]}: "
                  f"{base}, NΩ = {n_omega}", "",
                  f"The same seeds ({', '.join(map(str, seeds))}: those the refined mesh "
                  f"took to Π = {TARGET:g}) on the default mesh (h = 0.07) and refined "
                  f"({VARIANTS[fine][1].rsplit(', ', 1)[-1]}); the paths differ "
                  "(rearrangements), so only the bins compare.", ""]
        lines += harness.table(["Π bin", "h = 0.07", VARIANTS[fine][1].rsplit(", ", 1)[-1],
                                "refined against default"],
                               _mesh_rows(groups, n_omega, edges, fine)) + [""]
    return lines


SKIN_FREE_LEVELS = ("smooth_0.03", "smooth_0.03_h0.05", "smooth_0.03_h0.035")  # h ↓
SKIN_FREE_WIDTHS = ("smooth_0.03", "smooth_0.01")  # d̂ ↓, on the default mesh
SKIN_FREE_EDGES = np.array([3.0, 5.0, 7.0, 10.0 + 1e-9])  # the smooth part of the branch
SKIN_FREE_H = (0.07, 0.05, 0.035)  # the surface spacings of SKIN_FREE_LEVELS


def _common(groups: dict, n_omega: str, variants) -> list[list[dict]]:
    """The runs of each variant restricted to the seeds every variant took to the target."""
    runs = [groups.get((v, n_omega), []) for v in variants]
    seeds = set.intersection(*(_completed(rs) for rs in runs)) if runs else set()
    return [[r for r in rs if r["seed"] in seeds] for rs in runs]


def _skin_free_estimates(groups: dict, n_omega: str) -> list[dict]:
    """Per wide Π bin: μ of the smooth barrier at d̂ = 0.03 on h = 0.07, 0.05, 0.035 (the same
    seeds) with standard errors, the order the three observe, the d̂ factor μ(0.01)/μ(0.03)
    on the default mesh (both NΩ pooled, same seeds), and the estimate μ* = μ(h = 0.035) ×
    factor (nan where a level is missing). Its error bar adds in quadrature the finest mesh's
    standard error, the h error left if the convergence were only first order, |d₂|/(r − 1)
    with d₂ the last difference and r = 0.05/0.035 (an assumed slowest rate: the observed
    orders scatter too much to be used), and the whole d̂ correction (nothing is known below
    d̂ = 0.01).

    Beside it, μ*₃ = μ(h = 0.035) × the factor μ(0.003)/μ(0.03) measured on that mesh itself,
    at the fixed states of ``fixed_barrier.py --study small-dhat`` made on it
    (:func:`fixed_barrier.dhat_factor`); its error bar adds the factor's standard error
    too."""
    import fixed_barrier

    fixed = harness.read_data(fixed_barrier.NAME, required=False) or {}
    fixed_factor, fixed_se, _ = fixed_barrier.dhat_factor(
        fixed.get("small_dhat_states", {}), SKIN_FREE_H[-1])
    h = np.array(SKIN_FREE_H)
    levels = [runsets.binned(rs, "mu_linear", SKIN_FREE_EDGES)
              for rs in _common(groups, n_omega, SKIN_FREE_LEVELS)]
    pairs = [_common(groups, w, SKIN_FREE_WIDTHS) for w in N_OMEGAS]
    wide = [runsets.binned([r for p in pairs for r in p[i]], "mu_linear", SKIN_FREE_EDGES)
            for i in range(2)]
    out = []
    for b, (lo, hi) in enumerate(zip(SKIN_FREE_EDGES[:-1], SKIN_FREE_EDGES[1:], strict=True)):
        mu = np.array([lv[b][0] if lv[b][2] > 1 else np.nan for lv in levels])
        se = np.array([lv[b][1] for lv in levels])
        (m3, _, n3), (m1, _, n1) = wide[0][b], wide[1][b]
        factor = m1 / m3 if n3 > 1 and n1 > 1 else np.nan
        star = mu[2] * factor
        h_err = abs(mu[1] - mu[2]) / (h[1] / h[2] - 1.0)
        star3 = mu[2] * fixed_factor
        out.append({"lo": lo, "hi": min(hi, TARGET), "mu": mu, "se": se,
                    "order": harness.richardson(mu, h)[1] if np.isfinite(mu).all() else np.nan,
                    "factor": factor, "star": star,
                    "err": np.sqrt(se[2] ** 2 + h_err ** 2 + (star - mu[2]) ** 2),
                    "fixed_factor": (fixed_factor, fixed_se), "star3": star3,
                    "err3": np.sqrt(se[2] ** 2 + h_err ** 2 + (star3 - mu[2]) ** 2
                                    + (mu[2] * fixed_se) ** 2)})
    return out


def _skin_free_rows(groups: dict, n_omega: str) -> list[list]:
    rows = []
    for e in _skin_free_estimates(groups, n_omega):
        cells = [f"{m:.4f} ± {s:.4f}" if np.isfinite(m) else "—"
                 for m, s in zip(e["mu"], e["se"], strict=True)]
        rows.append([f"{e['lo']:g}–{e['hi']:g}", *cells,
                     f"{e['order']:.1f}" if np.isfinite(e["order"]) else "— (no monotone trend)",
                     f"{e['factor']:.4f}" if np.isfinite(e["factor"]) else "—",
                     f"{e['star']:.3f} ± {e['err']:.3f}" if np.isfinite(e["star"]) else "—",
                     "{:.4f} ± {:.4f}".format(*e["fixed_factor"])
                     if np.isfinite(e["fixed_factor"][0]) else "—",
                     f"{e['star3']:.3f} ± {e['err3']:.3f}" if np.isfinite(e["star3"]) else "—"])
    return rows


def _skin_free_lines(groups: dict) -> list[str]:
    if not any((SKIN_FREE_LEVELS[-1], w) in groups for w in N_OMEGAS):
        return []
    lines = ["### An estimate of the skin-free μ(Π)", "",
             "Smooth barrier, d̂ = 0.03, on h = 0.07, 0.05 and 0.035 (the seeds all three "
             "took to Π = 10; paths differ between meshes, so only the bins compare). The "
             "estimate is the finest mesh's μ times the d̂ factor μ(d̂ = 0.01)/μ(d̂ = 0.03) of "
             "the default mesh (both NΩ pooled, the seeds both took to Π = 10; it assumes the "
             "d̂ and h effects separate). Its error bar adds in quadrature the finest mesh's "
             "standard error (over states), the h error a first-order convergence would "
             "leave, |μ(0.05) − μ(0.035)|/(0.05/0.035 − 1), and the whole d̂ correction. "
             "Standard errors over the states of few runs understate the spread between "
             "packings. The last two columns take the d̂ factor from the finest mesh itself "
             "instead: μ(d̂ = 0.003)/μ(d̂ = 0.03) of the fixed states made on h = 0.035 "
             "(`fixed_barrier.md`, the d̂ steps on each source's own mesh; all Π together, "
             "so one factor for every bin), the product of the two mean paired steps; the "
             "error bar of μ*₃ adds that factor's standard error. Neither reaches d̂ → 0: "
             "the step 0.01 → 0.003 has not begun to shrink.", ""]
    for n_omega in N_OMEGAS:
        if (SKIN_FREE_LEVELS[-1], n_omega) not in groups:
            continue
        lines += [f"NΩ = {n_omega}:", "",
                  *harness.table(["Π bin", "h = 0.07", "h = 0.05", "h = 0.035",
                                  "observed order in h", "d̂ factor",
                                  "μ* (skin-free estimate)",
                                  "d̂ factor to 0.003 on h = 0.035 (fixed states)",
                                  "μ*₃ (with that factor)"],
                                 _skin_free_rows(groups, n_omega)), ""]
    figure = _skin_free_figure(groups, harness.output_dir(NAME) / "skin_free.png")
    return lines + [f"![μ(Π) as h → 0 and the skin-free estimate]({figure.name})", ""]


DHAT_LEVELS = ("smooth_0.03", "smooth_0.01", "smooth_0.003")  # d̂ ↓, on the default mesh
# d̂ = 0.03 → 0.01 on h = 0.07 and on h = 0.05: the skin-free estimate assumes the d̂ and h
# effects separate, i.e. the same step on both meshes
DHAT_MESH_LEVELS = ("smooth_0.03", "smooth_0.01", "smooth_0.03_h0.05", "smooth_0.01_h0.05")


def _seed_rows(groups: dict, n_omega: str, levels, steps) -> list[list]:
    """Per seed that every variant of ``levels`` took to the target, per wide Π bin: μ of each
    and the relative change of each (i, j) of ``steps``, μ_j/μ_i − 1 (the same packing, so
    the spread between packings drops out)."""
    rows, changes = [], {}
    bins = [f"{lo:g}–{min(hi, TARGET):g}"
            for lo, hi in zip(SKIN_FREE_EDGES[:-1], SKIN_FREE_EDGES[1:], strict=True)]
    seeds = sorted({r["seed"] for r in _common(groups, n_omega, levels)[0]})
    for seed in seeds:
        per = [runsets.binned([r for r in groups[(v, n_omega)] if r["seed"] == seed],
                              "mu_linear", SKIN_FREE_EDGES) for v in levels]
        for b, name in enumerate(bins):
            mu = [lv[b][0] for lv in per]
            change = [100 * (mu[j] / mu[i] - 1) for i, j in steps]
            changes.setdefault(name, []).append(change)
            rows.append([seed, name, *(f"{m:.4f} ± {lv[b][1]:.4f} ({lv[b][2]})"
                                       for m, lv in zip(mu, per, strict=True)),
                         *(f"{c:+.1f} %" for c in change)])
    if len(seeds) > 1:  # the packings are independent: mean ± standard error over seeds
        for name in bins:
            c = np.array(changes[name])
            se = c.std(axis=0, ddof=1) / np.sqrt(len(c))
            rows.append([f"mean of {len(seeds)}", name, *([""] * len(levels)),
                         *(f"{m:+.1f} ± {e:.1f} %" for m, e in zip(c.mean(axis=0), se,
                                                                 strict=True))])
    return rows


def _seed_tables(groups: dict, levels, steps, header, intro) -> list[str]:
    lines = []
    for n_omega in N_OMEGAS:
        rows = (_seed_rows(groups, n_omega, levels, steps)
                if all((v, n_omega) in groups for v in levels) else [])
        if rows:
            lines += (intro if not lines else []) + [f"NΩ = {n_omega}:", "",
                                                     *harness.table(header, rows), ""]
    return lines


def _dhat_seed_lines(groups: dict) -> list[str]:
    lines = _seed_tables(
        groups, DHAT_LEVELS, [(0, 1), (1, 2)],
        ["seed", "Π bin", "d̂ = 0.03", "d̂ = 0.01", "d̂ = 0.003", "0.03 → 0.01",
         "0.01 → 0.003"],
        ["### μ as d̂ → 0 on the same packings (smooth barrier, default mesh)", "",
         "The seeds that d̂ = 0.03, 0.01 and 0.003 all took to Π = 10, seed by seed. The "
         "estimate above takes the d̂ correction from the first step (0.03 → 0.01) only; "
         "where the second step changes μ as much or more, μ is not converged in d̂ at this "
         "mesh and that correction understates it.", ""])
    return lines + _seed_tables(
        groups, DHAT_MESH_LEVELS, [(0, 1), (2, 3)],
        ["seed", "Π bin", "d̂ = 0.03, h = 0.07", "d̂ = 0.01, h = 0.07", "d̂ = 0.03, h = 0.05",
         "d̂ = 0.01, h = 0.05", "0.03 → 0.01 at h = 0.07", "0.03 → 0.01 at h = 0.05"],
        ["### The d̂ step on two meshes, same packings (smooth barrier)", "",
         "The seeds that d̂ = 0.03 and 0.01 took to Π = 10 on both h = 0.07 and h = 0.05. "
         "The skin-free estimate multiplies the finest mesh's μ by the d̂ factor of the "
         "default mesh, which assumes the d̂ and h effects separate: the same step on both "
         "meshes. A step that shrinks as h falls means part of the d̂ effect is a mesh "
         "effect. The last rows: mean ± standard error of the steps over the seeds "
         "(independent packings).", ""])


# plain-polish variant: the same law and mesh with the definite polish
POLISH_PAIRS = {"smooth_0.03": "smooth_0.03_definite", "smooth_0.01": "smooth_0.01_definite",
                "smooth_0.03_h0.035": "smooth_0.03_h0.035_definite"}


def _largest_difference(a: np.ndarray, b: np.ndarray, relative: bool) -> str:
    d = np.abs(b - a) / (np.abs(a) if relative else 1.0)
    return f"{np.nanmax(d):.1e}" if np.isfinite(d).any() else "—"


def _run_end(run: dict, c: dict) -> str:
    if not c["phi"].size:
        return f"{run['status']}, no state"
    return (f"{run['status'].split(':')[0]}, {c['phi'].size} states, "
            f"Π = {c['pressure'][-1]:.2f}, {int(c['snes_iterations'][1:].sum())} its")


def _loaded_mu(c: dict) -> str:
    """Mean linear-response μ of the states from Π = 3 to the run's end (Π ≈ 10), where μ(Π)
    is nearly flat."""
    mu = c["mu_linear"][c["pressure"] >= 3.0]
    mu = mu[np.isfinite(mu)]
    return f"{mu.mean():.4f} ({mu.size})" if mu.size else "—"


def _polish_rows(data: dict) -> list[list]:
    """Per packing run with both polishes: how far the two paths coincide and where each ends."""
    empty = {key: np.zeros(0) for key in COLUMNS}  # a run that failed at its first state
    rows = []
    runs = data["runs"]
    pairs = sorted(((list(POLISH_PAIRS).index(a["variant"]), N_OMEGAS.index(a["n_omega"]),
                     a["seed"]), a, runs[twin])
                   for a in runs.values() if a["variant"] in POLISH_PAIRS
                   and (twin := _run_name(POLISH_PAIRS[a["variant"]], a["n_omega"], a["seed"]))
                   in runs)
    for _, a, b in pairs:
        ca, cb = ({**empty, **runsets.arrays(r)} for r in (a, b))
        k = min(ca["phi"].size, cb["phi"].size)
        # the same equilibria agree to ~1e-12, the first different one by > 1e-7
        apart = np.flatnonzero(~np.isclose(ca["phi"][:k], cb["phi"][:k], rtol=1e-9, atol=0.0))
        n = k if apart.size == 0 else int(apart[0])  # leading states in common
        rows.append([VARIANTS[a["variant"]][1], a["n_omega"], a["seed"], _run_end(a, ca),
                     _run_end(b, cb), f"{n} of {k}",
                     _largest_difference(ca["pressure"][:n], cb["pressure"][:n], True),
                     _largest_difference(ca["mu_linear"][:n], cb["mu_linear"][:n], False),
                     _loaded_mu(ca), _loaded_mu(cb)])
    return rows


def _polish_lines(data: dict) -> list[str]:
    rows = _polish_rows(data)
    if not rows:
        return []
    return ["### The definite polish against the plain one, same packings", "",
            "Each row is one packing run twice, once per polish (`--polish plain` and "
            "`definite`; all else equal). States in common: the leading states whose φ agree "
            "to 1e-9 (the same path); the largest relative difference of Π and the largest "
            "absolute difference of the linear-response μ over those states; then the mean μ of "
            "each run's states at Π = 3–10 (their number), which must agree where the paths "
            "part.", "",
            *harness.table(["variant", "NΩ", "seed", "plain polish", "definite polish",
                            "states in common", "largest relative ΔΠ", "largest Δμ (NkT)",
                            "μ at Π = 3–10, plain", "μ at Π = 3–10, definite"], rows),
            ""]


def _skin_free_figure(groups: dict, path: Path) -> Path:
    """Per NΩ: μ(Π) in 1-NkT bins on the three meshes (same seeds), and the estimate μ*."""
    edges = np.arange(0.0, TARGET + 1.0, 1.0)
    mid = 0.5 * (edges[:-1] + edges[1:])
    fig = harness.figure(figsize=(9, 3.8))
    axes = fig.subplots(1, len(N_OMEGAS), sharey=True)
    for ax, n_omega in zip(axes, N_OMEGAS, strict=True):
        for h, runs in zip((0.07, 0.05, 0.035), _common(groups, n_omega, SKIN_FREE_LEVELS),
                           strict=True):
            b = np.array(runsets.binned(runs, "mu_linear", edges))
            ok = b[:, 2] > 1
            ax.errorbar(mid[ok], b[ok, 0], yerr=b[ok, 1], marker="o", ms=3,
                        label=f"h = {h:g}")
        est = [(0.5 * (e["lo"] + e["hi"]), e["star"], e["err"])
               for e in _skin_free_estimates(groups, n_omega) if np.isfinite(e["star"])]
        if est:
            x, m, e = np.array(est).T
            ax.errorbar(x, m, yerr=e, fmt="s", color="k", capsize=3,
                        label="μ* (h → 0, d̂ → 0 estimate)")
        ax.set(xlabel="Π / NkT", title=f"smooth barrier, d̂ = 0.03, NΩ = {n_omega}")
        ax.legend(fontsize=7, loc="lower right")
    axes[0].set(ylabel="μ / NkT (tangent states)")
    fig.tight_layout()
    return harness.save_figure(fig, path)


def _figure(groups: dict, edges, path: Path) -> Path:
    fig = harness.figure(figsize=(11, 4.2))
    axes = fig.subplots(1, 3)
    mid = 0.5 * (edges[:-1] + edges[1:])
    for (variant, n_omega), runs in sorted(groups.items()):
        style = "--" if n_omega == "1/20" else "-"
        b = np.array(runsets.binned(runs, "mu_linear", edges))
        axes[0].errorbar(mid, b[:, 0], yerr=b[:, 1], ls=style, marker="o", ms=3,
                         label=f"{VARIANTS[variant][1]}, NΩ = {n_omega}")
        P, S = runsets.states(runs, "skin_fraction")
        order = np.argsort(P)
        axes[1].plot(P[order], S[order], ".", ms=2)
        P, phi = runsets.states(runs, "phi")
        axes[2].plot(phi, P, ".", ms=2)
    axes[0].set(xlabel="Π / NkT", ylabel="μ / NkT (tangent states, 1-NkT bins)")
    axes[1].set(xlabel="Π / NkT", ylabel="skin fraction 1 − A_gel/A_cell", yscale="log")
    axes[2].set(xlabel="φ", ylabel="Π / NkT")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    return harness.save_figure(fig, path)


def _facet_lines(data: dict) -> list[str]:
    """Facet kinematics per variant and NΩ: mean ± s.e. over the tangent snapshots."""
    per: dict = {}
    for key, f in data.get("facets", {}).items():
        r = data["runs"].get(key.split("/")[0])
        if r is not None and f.get("tangent") and "failed" not in f:
            per.setdefault((POOLED.get(r["variant"], r["variant"]), r["n_omega"]), []).append(f)
    if not per:
        return []
    rows = []
    for (variant, n_omega), states in sorted(per.items(), key=lambda kv: (
            list(VARIANTS).index(kv[0][0]), kv[0][1])):
        rows.append([VARIANTS[variant][1], n_omega, len(states),
                     *(harness.mean_se([harness.num(s[k]) for s in states]).rsplit(" (", 1)[0]
                       for k in ("slip_A", "strain_B_vertex", "delaunay_std"))])
    return ["### Facet kinematics on the snapshots (φ ≈ 1.5, 1.9, 2.1; tangent states)", "",
            "Per state one shear step ε = 1e-4: slip ω = A ε sin 2θ, facet strain between "
            "network vertices ε_L = B ε cos 2θ, the standard deviation of the Delaunay "
            "centroid strain over ε; mean ± s.e. over the states.", "",
            *harness.table(["variant", "NΩ", "states", "slip A", "facet strain B",
                            "Delaunay s.d."], rows), ""]


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    groups: dict = {}
    for r in data["runs"].values():
        groups.setdefault((POOLED.get(r["variant"], r["variant"]), r["n_omega"]), []).append(r)
    groups = dict(sorted(groups.items(), key=lambda kv: (list(VARIANTS).index(kv[0][0]),
                                                          kv[0][1])))
    edges = np.arange(0.0, TARGET + 1.0, 1.0)
    seeds = sorted({r["seed"] for r in data["runs"].values()})
    lines = [f"N = {N_SIDE**2}, seeds {', '.join(map(str, seeds))}, compressed to Π = "
             f"{TARGET:g} NkT with μ at every state; machine "
             f"{harness.machines_line(data)}.", "",
             "### Per variant", ""]
    lines += harness.table(["variant", "NΩ", "reached Π = 10", "skin fraction at Π = 10",
                            "φ at Π = 10", "Π/Π_mono − 1 (Π ≥ 0.5): mean (most negative)",
                            "largest contact-layer Π / network Π", "Newton its / step",
                            "wall per run (s)"], _summary_rows(groups)) + [""]
    notes = {"barrier": "The last column is the weighted line μ₀ + c d̂ through the d̂ that "
                        "reached the bin, at d̂ = 0: an assumed trend, not a measured limit "
                        "(with two d̂ it is the line through them; `contact_friction.md` shows "
                        "that the plain barrier's discretisation friction does not vanish as "
                        "d̂ → 0).",
             "smooth": "The last column compares the two smallest d̂ with runs in the bin "
                       "(relative difference, ± from the two standard errors): where it is "
                       "small, μ is converged in "
                       "d̂ at this mesh. The smooth barrier has no discretisation friction on "
                       "flat surfaces (`contact_friction.md`)."}
    for n_omega in N_OMEGAS:
        for prefix, note in notes.items():
            names = [VARIANTS[v][1] for v in _family(prefix)]
            if not any((v, n_omega) in groups for v in _family(prefix)):
                continue
            lines += [f"### μ(Π) as d̂ → 0, {names[0].split(',')[0]}, NΩ = {n_omega} "
                      "(default mesh)", "", note, ""]
            last = ("linear in d̂, at d̂ = 0" if prefix == "barrier" else
                    "smallest d̂ against the next (of those in the bin)")
            lines += harness.table(["Π bin", *names, last],
                                   _extrapolate(groups, n_omega, edges, prefix)) + [""]
        lines += _mesh_lines(groups, n_omega, edges)
        lines += [f"### μ(Π), every variant, NΩ = {n_omega}", ""]
        rows = [[f"{lo:g}–{hi:g}"] for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
        header = ["Π bin"]
        for (variant, w), runs in groups.items():
            if w != n_omega:
                continue
            header.append(VARIANTS[variant][1])
            bins = runsets.binned(runs, "mu_linear", edges)
            for row, (m, s, n) in zip(rows, bins, strict=True):
                row.append(f"{m:.4f} ± {s:.4f} ({n})" if n > 1 else "—")
        lines += harness.table(header, rows) + [""]
    lines += _skin_free_lines(groups) + _dhat_seed_lines(groups)
    lines += _polish_lines(data)
    lines += _facet_lines(data)
    figure = _figure(groups, edges, harness.output_dir(NAME) / "contact_models.png")
    lines += [f"![μ(Π), skin fraction, Π(φ)]({figure.name})", ""]
    return [harness.write_report(harness.output_dir(NAME) / "contact_models.md", lines,
                                 force=args.force), figure]


def options(p) -> None:
    p.add_argument("--seeds", default="1-6")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--only", default="", help="comma list of variants (default: all)")
    p.add_argument("--n-omega", default="", help=f"comma list of {N_OMEGAS} (default: all)")
    p.add_argument("--collect-only", action="store_true",
                   help="launch nothing: collect the runs that have ended")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
