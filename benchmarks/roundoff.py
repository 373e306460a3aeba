"""Round-off in the solver: the same runs with ``--roundoff plain`` and ``--roundoff resolved``.

``plain`` is the solver as it was: the energy line search compares total energies (|E| ≈
5e4–1e5 NkT, whose round-off near jamming, ~1e-9, is as large as a Newton step's gain), and a
solve is accepted at ``atol`` alone (at high pressure a stiff barrier's ‖∇E‖ cannot get below
~1e-9: one unit in the last place of the unknowns moves it by that much). ``resolved`` (the
default) searches on the energy change from the solve's start and accepts ‖∇E‖ at its
measured round-off floor within 10 × atol (``solver/minimiser.py``).

Cases: the two plain-barrier runs of ``high_pressure.py`` that stopped (N = 16, d̂ = 0.03, to
Π = 30 NkT without μ; NΩ = 1/754 seed 1 stopped at Π = 26.6, 1/133 seed 2 near jamming at
0.89), both modes run here; and 36-particle ensemble members (to Π = 10 with μ at every
state) in the resolved mode, whose plain runs are those of ``ensemble_statistics.json`` and
``ensemble_barrier.json`` (``plain`` repeats them bit for bit: the reruns of
``branch_end.py``). Reported per run and mode: how it ended, the highest Π, accepted states,
rejected steps and their Newton iterations, iterations per state (all, and at Π ≥ 3), wall
time; and for runs that both reach a Π, μ (strain step, tangent states) per Π bin.

    python benchmarks/roundoff.py [--cases barrier,np,hp] [--only NAMES] [--workers 2]
    python benchmarks/roundoff.py --report-only
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import harness
import high_pressure
import numpy as np

NAME = "roundoff"
OUT = harness.OUTPUT / NAME
MODES = ("plain", "resolved")
COLUMNS = ("phi", "pressure", "mu_step", "snes_iterations", "wall_s")
SMOOTH = ["--contact", "smooth-barrier", "--barrier-width", "0.03", "--polish", "plain"]
# name: (group, n, NΩ, seed, target Π, options, where the plain run is stored or None)
CASES = {
    "hp_n4_nomega1_754_seed1": ("hp", 4, "1/754", 1, 30.0, high_pressure.extra("barrier"),
                                None),
    "hp_n4_nomega1_133_seed2": ("hp", 4, "1/133", 2, 30.0, high_pressure.extra("barrier"),
                                None),
    "np_n6_nomega1_754_seed4": ("np", 6, "1/754", 4, 10.0, [], "ensemble_statistics"),
    "np_n6_nomega1_133_seed5": ("np", 6, "1/133", 5, 10.0, [], "ensemble_statistics"),
    "np_n6_nomega1_20_seed5": ("np", 6, "1/20", 5, 10.0, [], "ensemble_statistics"),
    "barrier_n6_nomega1_754_seed1": ("barrier", 6, "1/754", 1, 10.0, SMOOTH,
                                     "ensemble_barrier"),
}


def _jobs(groups) -> list[tuple[str, str]]:
    """(case, mode) to run, in the order of ``groups`` (the longest first keeps both workers
    busy to the end)."""
    return [(name, mode) for group in groups for name, case in CASES.items()
            if case[0] == group for mode in MODES if mode == "resolved" or case[6] is None]


def _record(path: Path) -> dict:
    from hydrogel_dolfinx.analysis.statistics import load_run

    r = load_run(path)
    return {"status": r["status"], "rejected_steps": r["info"].get("rejected_steps", 0),
            "rejected_iterations": r["info"].get("rejected_iterations", 0),
            "run_wall_s": r["info"].get("wall_s"), "machine": harness.machine(),
            "columns": {k: r["columns"][k].tolist() for k in COLUMNS if k in r["columns"]}}


def _stored(name: str) -> dict:
    """The plain run of a 36-particle case, as its ensemble's data file holds it."""
    group, n, n_omega, seed, _, _, source = CASES[name]
    run = harness.read_data(source)["runs"][f"n{n}_nomega{n_omega.replace('/', '_')}_seed{seed}"]
    if run.get("roundoff", "plain") != "plain":
        raise harness.HarnessError(f"{source}: {name} is no longer a plain run")
    return {"status": run["status"], "rejected_steps": run["rejected_steps"],
            "rejected_iterations": run["rejected_iterations"], "run_wall_s": run["run_wall_s"],
            "source": f"benchmarks/data/{source}.json",
            "columns": {k: run["columns"][k] for k in COLUMNS}}


def _evaluation_cost(path: Path, repeats: int = 20) -> dict:
    """Milliseconds per evaluation at a run's last state: the total energy (UFL part), the
    energy change (both modes' line-search energies), the residual, and one round-off floor
    (the resolved mode's extra work, against a Newton iteration of 200–500 ms)."""
    import time

    from dolfinx import fem
    from mpi4py import MPI

    from hydrogel_dolfinx.model import PackingModel

    model = PackingModel.from_run(path, comm=MPI.COMM_SELF)
    eq = model.solver
    eq._u_start.x.array[:] = model.u.x.array

    def timed(f, n=repeats):
        t = time.perf_counter()
        for _ in range(n):
            f()
        return 1e3 * (time.perf_counter() - t) / n

    out = {"energy_total_form": timed(lambda: fem.assemble_scalar(eq._E)),
           "energy_change_form": timed(lambda: fem.assemble_scalar(eq._E_change)),
           "energy_with_items": timed(eq.energy), "residual": timed(eq.assemble_residual),
           "residual_floor": timed(eq.residual_floor, 5), "dofs": model.statistics()["dofs"],
           "state_of": path.name, "machine": harness.machine()}
    model.close()
    return out


def run(args) -> None:
    from hydrogel_dolfinx.protocols.ensemble import launch

    jobs = [j for j in _jobs(args.cases.split(",")) if not args.only
            or j[0] in args.only.split(",")]

    def one(job):
        name, mode = job
        _, n, n_omega, seed, target, extra, _ = CASES[name]
        return launch(OUT / "runs", n, n_omega, seed, target, name=f"{name}_{mode}",
                      extra=[*extra, "--roundoff", mode])

    with ThreadPoolExecutor(args.workers) as pool:
        paths = list(pool.map(one, jobs))
    harness.check_runs(paths)
    data = harness.read_data(NAME, required=False) or {"runs": {}}
    for (name, mode), path in zip(jobs, paths, strict=True):
        data["runs"].setdefault(name, {})[mode] = _record(path)
        # the ensemble's plain run, taken once: a member of that ensemble run again later
        # (resolved) must not stand in for it
        if CASES[name][6] is not None and "plain" not in data["runs"][name]:
            data["runs"][name]["plain"] = _stored(name)
    cost = OUT / "runs" / "np_n6_nomega1_20_seed5_resolved"
    if (cost / "checkpoint.npz").exists():
        data["evaluation_ms"] = _evaluation_cost(cost)
    harness.write_data(NAME, data)


def _columns(record: dict) -> dict:
    return {k: np.array([harness.num(v) for v in record["columns"][k]], dtype=float)
            for k in COLUMNS}


def _row(name: str, mode: str, record: dict) -> list[str]:
    c = _columns(record)
    its, p = c["snes_iterations"], c["pressure"]
    high = p >= 3.0
    return [name, mode, record["status"], f"{np.nanmax(p):.2f}", str(p.size),
            f"{record['rejected_steps']} ({record['rejected_iterations']})",
            f"{np.nansum(its) / max(p.size, 1):.1f}",
            f"{np.nanmean(its[high]):.1f}" if high.any() else "–",
            f"{np.nansum(its) + (record['rejected_iterations'] or 0):.0f}",
            f"{record['run_wall_s']:.0f}"]


def _mu_rows(name: str, runs: dict) -> list[list[str]]:
    """μ per 1-NkT bin of Π (tangent states' strain-step μ, the mean over the bin's states)
    up to the lower of the two runs' highest Π."""
    cols = {m: _columns(runs[m]) for m in MODES}
    top = min(np.nanmax(c["pressure"]) for c in cols.values())
    rows = []
    for lo in range(int(np.floor(top))):
        cells = []
        for m in MODES:
            c = cols[m]
            sel = (c["pressure"] >= lo) & (c["pressure"] < lo + 1) & np.isfinite(c["mu_step"])
            cells.append((c["mu_step"][sel].mean(), sel.sum()) if sel.any() else (np.nan, 0))
        (a, na), (b, nb) = cells
        rows.append([name, f"{lo}–{lo + 1}", f"{a:.4f} ({na})", f"{b:.4f} ({nb})",
                     f"{b / a - 1:+.1%}" if na and nb else "–"])
    return rows


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    table, mu = [], []
    for name, runs in data["runs"].items():
        for mode in MODES:
            if mode in runs:
                table.append(_row(name, mode, runs[mode]))
        if all(m in runs for m in MODES) and CASES[name][0] != "hp":
            mu += _mu_rows(name, runs)
    lines = [__doc__.split("\n\n")[0], "",
             "Runs in `benchmarks/output/roundoff/runs`; the plain 36-particle runs are those "
             "of the ensembles' data files (their wall times: the machines of those ensembles, "
             "the same type as this one for seeds 4–5 and the barrier run). "
             + harness.machines_line(data), "",
             "Newton iterations per accepted state (all states; Π ≥ 3), and in all (accepted "
             "and rejected):", ""]
    lines += harness.table(["run", "mode", "status", "highest Π", "states",
                            "rejected steps (iterations)", "its / state", "its / state, Π ≥ 3",
                            "its in all", "wall (s)"], table) + [""]
    cost = data.get("evaluation_ms")
    if cost:
        lines += [f"Cost of one evaluation at the last state of `{cost['state_of']}` "
                  f"({cost['dofs']} dofs, ms): total energy form {cost['energy_total_form']:.2f}, "
                  f"energy-change form {cost['energy_change_form']:.2f}, energy with the "
                  f"items {cost['energy_with_items']:.1f}, residual {cost['residual']:.1f}, "
                  f"one round-off floor {cost['residual_floor']:.1f} "
                  f"({harness.machine_line(cost['machine'])}).", ""]
    if mu:
        lines += ["μ (strain step, tangent states) per Π bin, mean (states), resolved against "
                  "plain:", ""]
        lines += harness.table(["run", "Π bin", "plain", "resolved", "resolved / plain − 1"],
                               mu) + [""]
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force)]


def options(p) -> None:
    p.add_argument("--cases", default="barrier,np,hp",
                   help="groups of cases: hp (N = 16 to Π = 30, both modes), np and barrier "
                   "(N = 36, resolved; plain from the ensembles' data)")
    p.add_argument("--only", default="", help="case names to take, comma-separated")
    p.add_argument("--workers", type=int, default=2)


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
