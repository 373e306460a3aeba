"""MUMPS's analysis on one process (METIS, what the package uses) against its parallel analysis
(ICNTL(28) = 2 with PT-SCOTCH, ICNTL(29) = 1), on the Hessians of saved packing states.

On several ranks a Newton iteration's factorisation is the part that gains least (profile.md),
and its analysis runs on one process. For each state and setting, on the ranks it is started
with: the time of an analysis and factorisation of a new matrix, and of a numeric-only
refactorisation (medians of ``--repeats``), the factor's entries (INFOG(29)) and flops
(RINFOG(3)), the inertia and the residual of one solve. Run it on one rank too (the default
setting only): the numeric speed-up of the factorisation. Each invocation adds its rows.

    mpiexec -n 2 python benchmarks/mumps_analysis.py [--repeats 9]
    python benchmarks/mumps_analysis.py            (one rank)
    python benchmarks/mumps_analysis.py --report-only

The states are the final ones of runs other benchmarks make (git-ignored run folders):
``profile`` (36 particles, default mesh, Π ≈ 2) and ``scaling`` (36 and 64 particles,
coarse mesh, Π ≈ 0.5). Raw results: ``benchmarks/data/mumps_analysis.json``.
"""

from __future__ import annotations

import time

import harness
import numpy as np

NAME = "mumps_analysis"
PROFILE_RUN = "engine of 2026-12-22, 1 rank, 1 BLAS thread"
STATES = {  # label: (run folder under benchmarks/output, the command that makes it)
    "N = 36, default mesh, Π ≈ 2": (f"profile/runs/{PROFILE_RUN}",
                                     f"python benchmarks/profile.py --variant '{PROFILE_RUN}'"),
    "N = 36, coarse mesh, Π ≈ 0.5": ("scaling/runs/n6_np1",
                                      "python benchmarks/scaling.py --sizes 6 --ranks 1"),
    "N = 64, coarse mesh, Π ≈ 0.5": ("scaling/runs/n8_np1",
                                      "python benchmarks/scaling.py --sizes 8 --ranks 1"),
}
SETTINGS = {"sequential analysis (METIS)": {28: 1, 7: 5},
            "parallel analysis (PT-SCOTCH)": {28: 2, 29: 1}}


def _measure(A, b, icntl: dict, repeats: int) -> dict:
    from mpi4py import MPI

    from hydrogel_dolfinx.solver.linalg import DirectSolver

    comm = A.getComm().tompi4py()
    fresh, numeric = [], []
    for _ in range(repeats):
        solver = DirectSolver(comm, icntl)
        comm.Barrier()
        t0 = time.perf_counter()
        factor = solver.factorise(A)
        fresh.append(comm.allreduce(time.perf_counter() - t0, op=MPI.MAX))
        # a new matrix state (values unchanged: 1e-300 is below the diagonal's last bit), so
        # the next factorisation is numeric only (a shift by 0 would be skipped)
        A.shift(1e-300)
        comm.Barrier()
        t0 = time.perf_counter()
        factor = solver.factorise(A)
        numeric.append(comm.allreduce(time.perf_counter() - t0, op=MPI.MAX))
        assert solver.symbolic == 1 and solver.numeric == 2
        result = {"inertia": solver.inertia(), "ordering": int(factor.getMumpsInfog(7)),
                  "entries": int(factor.getMumpsInfog(29)),
                  "flops": float(factor.getMumpsRinfog(3))}
        x = solver.solve(b)
        r = b.duplicate()
        A.mult(x, r)
        r.axpy(-1.0, b)
        result["residual"] = r.norm() / b.norm()
        solver.destroy()
    # INFOG(29) < 0 counts millions of entries
    entries = result["entries"] if result["entries"] >= 0 else -result["entries"] * 10**6
    return {**result, "entries": entries, "fresh_s": fresh, "numeric_s": numeric,
            "analysis_s": float(np.median(fresh) - np.median(numeric))}


def run(args) -> None:
    from mpi4py import MPI

    from hydrogel_dolfinx.model import PackingModel

    comm = MPI.COMM_WORLD
    data = harness.read_data(NAME, required=False) or {"states": {}}
    for label, (folder, command) in STATES.items():
        path = harness.OUTPUT / folder
        if not (path / "checkpoint.npz").exists():
            raise harness.HarnessError(f"{harness.relative(path)} is missing (run folders are "
                                       f"not committed): make it with `{command}`")
        model = PackingModel.from_run(path, comm=comm)
        A = model.solver.assemble_hessian()
        # a right-hand side in the range of A (a state's Hessian can be singular: the
        # packing's translations, rattlers), so every factorisation must reproduce it
        r, b = A.createVecs()
        r.setRandom()  # PETSc's default generator: the same r on every run
        A.mult(r, b)
        settings = SETTINGS if comm.size > 1 else dict(list(SETTINGS.items())[:1])
        measured = {name: _measure(A, b, icntl, args.repeats) for name, icntl in
                    settings.items()}
        # every invocation is kept: on this VM the same factorisation varies by up to 1.5×
        # between invocations minutes apart, more than within one
        entry = data["states"].setdefault(label, {"dofs": A.getSize()[0], "runs": []})
        entry["runs"] += [{"ranks": comm.size, "setting": name, **m}
                          for name, m in measured.items()]
        model.close()
    if comm.rank == 0:
        harness.write_data(NAME, data)


def _median(runs: list, key: str) -> float:
    return float(np.median([np.median(r[key]) for r in runs]))


def _spread(runs: list, key: str) -> str:
    """Median over invocations of each invocation's median, and their range, in ms."""
    values = [1e3 * np.median(r[key]) for r in runs]
    return f"{np.median(values):.0f} ({min(values):.0f}–{max(values):.0f})"


def report(args) -> list:
    from mpi4py import MPI

    if MPI.COMM_WORLD.rank != 0:
        return []
    data = harness.read_data(NAME)
    rows = []
    for label, entry in data["states"].items():
        groups: dict = {}
        for r in entry["runs"]:
            groups.setdefault((r["ranks"], r["setting"]), []).append(r)
        serial = groups.get((1, next(iter(SETTINGS))))
        for (ranks, name), runs in sorted(groups.items()):
            last = runs[-1]
            speedup = (f"{_median(serial, 'numeric_s') / _median(runs, 'numeric_s'):.2f}×"
                       if serial and ranks > 1 else "—")
            rows.append([label, entry["dofs"], ranks, name, len(runs), last["ordering"],
                         f"{last['entries'] / 1e6:.2f}", f"{last['flops']:.2e}",
                         f"{1e3 * np.median([r['analysis_s'] for r in runs]):.0f}",
                         _spread(runs, "numeric_s"), speedup,
                         "/".join(str(k) for k in last["inertia"]),
                         f"{max(r['residual'] for r in runs):.1e}"])
    lines = [f"MUMPS LDLᵀ of the Hessian of saved states ({harness.machines_line(data)}). "
             "Each invocation times every setting `--repeats` times; the table gives the "
             "median over invocations of each one's median, with their range. Analysis: a "
             "factorisation of a new matrix less a numeric-only one; numeric: a "
             "refactorisation; speed-up: numeric time on one rank over that on these ranks. "
             "Ordering: INFOG(7) (5 METIS; for the parallel analysis the ordering of "
             "ICNTL(29)); b = A r for a random r. A state's Hessian may be singular to "
             "round-off (the packing's translation, rattlers), so the inertia's one "
             "negative or zero pivot can change with the ordering.", "",
             *harness.table(["state", "dofs", "ranks", "analysis", "invocations", "INFOG(7)",
                             "factor entries (M)", "flops", "analysis (ms)", "numeric (ms)",
                             "numeric speed-up", "inertia (−/0/+)", "‖Ax − b‖/‖b‖"], rows),
             ""]
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force)]


def options(parser) -> None:
    parser.add_argument("--repeats", type=int, default=7)


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
