"""Where the wall time of a compression goes: one run, every part timed.

A packing of 36 particles (``--n 6``; NΩ = 1/133, seed 1, default mesh) is compressed from
jamming to a target Π with μ at every state. Named timers wrap the package's own functions
(nothing in the package is changed): UFL assembly of the residual and the Hessian, the
contact item (node pairs, or the barrier with ``--contact``: update, energy, gradient,
Hessian), the LDLᵀ factorisation split by PETSc's own log into
the symbolic analysis and the numeric factorisation, the triangular solves, the energies of
the line search, the contact's step limit (a row of its own since 2026-12-25; before, inside
"step limits"), the inertia checks, μ (both routes), measurements and files. What no timer
covers is Python and PETSc overhead between them. Timers nest (the contact's energy runs
inside a line-search energy): the table gives each part's own time, its children's removed.

    python benchmarks/profile.py [--n 6] [--target-pressure 2] [--newton-iterations K]
                                 [--contact MODEL] [--variant NAME]
    mpiexec -n 2 python benchmarks/profile.py --variant NAME --compare-with SERIAL_NAME
    python benchmarks/profile.py --report-only

Each variant (the engine as it is at the time of measuring, named by ``--variant``) is kept
in ``benchmarks/data/profile.json``, so a later engine is compared with an earlier one.
Under MPI every rank times its own parts; the report gives the slowest rank's time per part
and, against a one-rank variant of the same engine and machine (``--compare-with``), each
part's time per Newton iteration on both: the parts that do not shrink on two ranks (the
contact kernel runs on the gathered surface of every rank) bound the speed-up.

The rows of ``compression.csv`` count the iterations of accepted steps only; the profile also
counts those of every solve (rejected steps, saddle retries, μ's strain step), the work the
wall time pays for.
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import functools
import time
from collections import defaultdict
from pathlib import Path

import harness

from hydrogel_dolfinx.config import CONTACT_MODELS

NAME = "profile"
PARTS = [  # (label, module, qualified attribute)
    ("residual assembly", "hydrogel_dolfinx.solver.minimiser", "Equilibrium.assemble_residual"),
    ("Hessian assembly", "hydrogel_dolfinx.solver.minimiser", "Equilibrium.assemble_hessian"),
    ("line-search energies", "hydrogel_dolfinx.solver.minimiser", "Equilibrium._objective"),
    ("step limits (max_step)", "hydrogel_dolfinx.solver.minimiser", "Equilibrium._precheck"),
    ("factorisation (MUMPS)", "hydrogel_dolfinx.solver.linalg", "DirectSolver.factorise"),
    ("definite shift search", "hydrogel_dolfinx.solver.linalg", "definite_shift"),
    *((f"contact: {part}", module, f"{item}.{method}")
      for module, item in (("hydrogel_dolfinx.contact.node_pair_item", "ContactItem"),
                           ("hydrogel_dolfinx.contact.barrier_item", "BarrierItem"))
      for part, method in (("update", "update"), ("energy", "energy"),
                           ("gradient", "add_residual"), ("Hessian", "add_jacobian"),
                           ("pattern", "insert_sparsity"), ("admissible", "admissible"),
                           ("step limit", "max_step"))),
    ("domain J > 1", "hydrogel_dolfinx.solver.domain", "JacobianDomain.admissible"),
    ("inertia checks", "hydrogel_dolfinx.model", "PackingModel.negative_eigenvalues"),
    ("saddle escapes", "hydrogel_dolfinx.protocols.relaxation", "escape_saddle"),
    ("μ linear response", "hydrogel_dolfinx.analysis.shear", "shear_modulus_linear"),
    ("μ strain step", "hydrogel_dolfinx.analysis.shear", "shear_modulus_step"),
    ("measurements", "hydrogel_dolfinx.model", "PackingModel.observables"),
    ("files (checkpoint, table)", "hydrogel_dolfinx.storage.rundir", "RunDirectory.save"),
    ("rigid-disk stage", "hydrogel_dolfinx.protocols.compression", "jam_disks"),
]
ONCE = "rigid-disk stage"
LABELS = list(dict.fromkeys(label for label, _, _ in PARTS))  # a part may wrap several items


class Timers:
    """Inclusive and exclusive (children removed) wall time per label."""

    def __init__(self):
        self.total = defaultdict(float)
        self.own = defaultdict(float)
        self.calls = defaultdict(int)
        self._stack: list[list] = []

    def wrap(self, label: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            frame = [label, 0.0]
            self._stack.append(frame)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                self._stack.pop()
                self.total[label] += dt
                self.own[label] += dt - frame[1]
                self.calls[label] += 1
                if self._stack:
                    self._stack[-1][1] += dt
        return timed


def _install(timers: Timers) -> None:
    import importlib

    for label, module, attr in PARTS:
        mod = importlib.import_module(module)
        owner, name = (mod, attr) if "." not in attr else (getattr(mod, attr.split(".")[0]),
                                                           attr.split(".")[1])
        setattr(owner, name, timers.wrap(label, getattr(owner, name)))


def _count_solves(counts: dict) -> None:
    """Add every solve's Newton iterations to ``counts`` (accepted or not)."""
    from hydrogel_dolfinx.solver.minimiser import Equilibrium

    solve = Equilibrium.solve

    @functools.wraps(solve)
    def counted(self):
        result = solve(self)
        counts["solves"] += 1
        counts["iterations"] += result.iterations
        counts["failed"] += not result.converged
        counts["failed_iterations"] += 0 if result.converged else result.iterations
        return result

    Equilibrium.solve = counted


def _petsc_events() -> dict:
    from petsc4py import PETSc

    out = {}
    for event in ("MatCholFctrSym", "MatCholFctrNum", "MatSolve"):
        info = PETSc.Log.Event(event).getPerfInfo()
        out[event] = {"time": float(info["time"]), "count": int(info["count"])}
    return out


def run(args) -> None:
    from mpi4py import MPI
    from petsc4py import PETSc

    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

    comm = MPI.COMM_WORLD
    data = harness.read_data(NAME, required=False) or {"variants": {}}
    if args.compare_with and args.compare_with not in data["variants"]:
        raise harness.HarnessError(f"--compare-with {args.compare_with!r}: no such variant in "
                                   f"{harness.relative(harness.data_path(NAME))}")
    PETSc.Log.begin()
    timers = Timers()
    _install(timers)
    counts = defaultdict(int)
    _count_solves(counts)
    out = harness.output_dir(NAME) / "runs" / args.variant
    if out.exists():  # a resumed run would profile only its remainder
        raise harness.HarnessError(f"{out} exists: a profile covers a whole run; remove it or "
                                   "name another --variant")
    budget = {"newton_iterations": args.newton_iterations} if args.newton_iterations else {}
    # every row so far was profiled with the plain polish, then every contact's default
    config = PackingConfig(n=args.n, seed=1, n_omega=1 / 133, contact=args.contact,
                           polish="plain", **budget)
    t0 = time.perf_counter()
    rows = compress(config, CompressionControl(target_pressure=args.target_pressure),
                    out, comm=comm, progress=False)
    wall = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    ranks = comm.gather({"own": dict(timers.own), "total": dict(timers.total),
                         "calls": dict(timers.calls), "petsc": _petsc_events()})
    if comm.rank != 0:
        return
    slowest = {label: max(r["own"].get(label, 0.0) for r in ranks) for label in timers.own}
    data["variants"][args.variant] = {
        "n": args.n, "target_pressure": args.target_pressure, "wall_s": wall,
        "contact": args.contact,
        "states": len(rows), "newton_iterations": int(sum(r["snes_iterations"] for r in rows)),
        "ranks": comm.size, "compare_with": args.compare_with or None,
        "newton_budget": config.newton_iterations, "solves": dict(counts),
        # one rank: its own times; several: the slowest rank's per part, and every rank's
        "own": slowest, "total": ranks[0]["total"], "calls": ranks[0]["calls"],
        "petsc": ranks[0]["petsc"], "per_rank": ranks if comm.size > 1 else None,
        "machine": harness.machine()}
    # read again: variants profiled at the same time in other processes are kept
    stored = harness.read_data(NAME, required=False) or {"variants": {}}
    stored["variants"][args.variant] = data["variants"][args.variant]
    harness.write_data(NAME, stored)


def _iterations(v: dict) -> tuple[int, str]:
    """The Newton iterations the wall time paid for: every solve's where they were counted
    (variants profiled since), else the accepted states' rows; and which."""
    if v.get("solves"):
        return max(v["solves"]["iterations"], 1), "every solve's"
    return max(v["newton_iterations"], 1), "the rows'"


def _per_iteration(v: dict) -> dict:
    """Own time per Newton iteration of every part (the slowest rank's), and the rest; the
    rigid-disk stage, done once before any Newton iteration, is left out."""
    its = _iterations(v)[0]
    out = {label: v["own"].get(label, 0.0) / its for label in LABELS if label != ONCE}
    out["not covered (Python, PETSc glue)"] = (v["wall_s"] - sum(v["own"].values())) / its
    return out


def _compare(name: str, v: dict, serial: dict, serial_name: str) -> list[str]:
    """Each part's time per Newton iteration on one rank and on v's ranks."""
    a, b = _per_iteration(serial), _per_iteration(v)
    rows = [[label, f"{1e3 * a[label]:.1f}", f"{1e3 * b[label]:.1f}",
             f"{a[label] / b[label]:.2f}" if b[label] > 0 else ""]
            for label in a if a[label] >= 0.005 * sum(a.values())]
    ta, tb = sum(a.values()), sum(b.values())
    # the parts that did not shrink (within 5 %), as a share of the one-rank iteration:
    # Amdahl's bound with everything else divided perfectly
    fixed = sum(a[k] for k in a if b[k] > 0 and a[k] / b[k] < 1.05) / ta
    p = v["ranks"]
    return [f"### {p} ranks against 1: {name} beside {serial_name}", "",
            "Own time per Newton iteration (ms; the slowest rank's on several ranks). Parts "
            "below 0.5 % of the one-rank iteration are left out.", "",
            *harness.table(["part", "1 rank", f"{p} ranks", "speed-up"], rows), "",
            f"Per Newton iteration: {1e3 * ta:.0f} ms on 1 rank, {1e3 * tb:.0f} ms on {p} "
            f"({ta / tb:.2f}×; the rigid-disk stage, once per run, left out: "
            f"{serial['own'].get(ONCE, 0.0):.0f} s and {v['own'].get(ONCE, 0.0):.0f} s); "
            f"whole run {serial['wall_s']:.0f} s against {v['wall_s']:.0f} s "
            f"({serial['newton_iterations']} and {v['newton_iterations']} iterations: the "
            f"paths differ after a rearrangement). The parts that do not shrink (by less than "
            f"5 %) take {100 * fixed:.0f} % of the one-rank iteration; with the rest divided "
            f"perfectly, {p} ranks could give at most {1 / (fixed + (1 - fixed) / p):.2f}×.",
            ""]


def report(args) -> list[Path]:
    from mpi4py import MPI

    if MPI.COMM_WORLD.rank != 0:
        return []
    data = harness.read_data(NAME)
    lines = ["One compression per variant (N = 36 unless named, NΩ = 1/133, seed 1, default "
             "mesh, jamming → Π target, μ at every state); own time of each part, children "
             "removed.", ""]
    for name, v in data["variants"].items():
        wall = v["wall_s"]
        its, counted = _iterations(v)
        petsc = v["petsc"]
        ranks = v.get("ranks", 1)
        on = (f"{ranks} ranks (slowest rank per part), " if ranks > 1 else "") + \
            harness.machine_line(v["machine"])
        lines += [f"### {name}: {v['states']} states, {v['newton_iterations']} Newton "
                  f"iterations, {wall:.0f} s", "", f"N = {v['n'] ** 2}; target Π = "
                  f"{v['target_pressure']:g}; contact {v.get('contact', 'node-pair')}; {on}.",
                  ""]
        rows = []
        for label in LABELS:
            own = v["own"].get(label, 0.0)
            rows.append([label, f"{own:.1f}", f"{100 * own / wall:.1f} %",
                         v["calls"].get(label, 0)])
        rest = wall - sum(v["own"].values())
        rows.append(["not covered (Python, PETSc glue)", f"{rest:.1f}",
                     f"{100 * rest / wall:.1f} %", ""])
        lines += harness.table(["part", "own time (s)", "share", "calls"], rows) + [""]
        solves = v.get("solves")
        if solves:
            lines += [f"Newton budget {v['newton_budget']} iterations per solve phase. Every "
                      f"solve: {solves['solves']}, {solves['iterations']} Newton iterations "
                      f"({v['newton_iterations']} in the accepted states' rows); "
                      f"{solves['failed']} failed, with {solves['failed_iterations']} "
                      "iterations.", ""]
        sym, num = petsc["MatCholFctrSym"], petsc["MatCholFctrNum"]
        lines += [f"MUMPS (PETSc log): symbolic analysis {sym['time']:.1f} s in "
                  f"{sym['count']} calls, numeric factorisation {num['time']:.1f} s in "
                  f"{num['count']} calls ({1e3 * num['time'] / max(num['count'], 1):.0f} ms "
                  f"each), triangular solves {petsc['MatSolve']['time']:.1f} s. Per Newton "
                  f"iteration ({counted}): {1e3 * wall / its:.0f} ms in all, of which "
                  f"{1e3 * (sym['time'] + num['time']) / its:.0f} ms factorisation"
                  + (" (rank 0)." if ranks > 1 else "."), ""]
        base = v.get("compare_with")
        if base:
            lines += _compare(name, v, data["variants"][base], base)
    return [harness.write_report(harness.output_dir(NAME) / "profile.md", lines,
                                 force=args.force)]


def options(parser) -> None:
    parser.add_argument("--n", type=int, default=6)
    parser.add_argument("--target-pressure", type=float, default=2.0)
    parser.add_argument("--newton-iterations", type=int, default=0,
                        help="Newton iterations per solve phase (default: the package's)")
    parser.add_argument("--variant", default="engine")
    parser.add_argument("--contact", default="node-pair", choices=CONTACT_MODELS,
                        help="contact model, with its defaults (d̂ = 0.03 for the barriers)")
    parser.add_argument("--compare-with", default="",
                        help="a one-rank variant of the same engine to set this one beside")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
