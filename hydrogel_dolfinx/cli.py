"""Command-line interface ``hydrogel-dolfinx``.

Each subcommand is registered by one function ``_add_<name>(subparsers)`` listed in
``_SUBCOMMANDS``; it builds its sub-parser and sets ``run=<callable(args) -> int>``. Run
functions raise :class:`UsageError` for bad input, which ``main`` turns into
``hydrogel-dolfinx: error: ...`` and exit code 2. Heavy modules (DOLFINx, matplotlib) are
imported inside the run functions, so ``--help`` and ``monolith`` stay light.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from hydrogel_dolfinx import __version__
from hydrogel_dolfinx.parameters import parse_fraction

__all__ = ["UsageError", "build_parser", "main", "parse_fraction"]

PROG = "hydrogel-dolfinx"


class UsageError(ValueError):
    """Invalid command-line input; the message names the offending option."""


def _parse_list(text: str, option: str) -> list[tuple[str, float]]:
    """Comma-separated numbers of ``option`` as (original text, value) pairs."""
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise UsageError(f"{option}: expected a comma-separated list of numbers, got {text!r}")
    try:
        return [(item, parse_fraction(item)) for item in items]
    except ValueError as err:
        raise UsageError(f"{option}: {err}") from None


def _file_tag(text: str) -> str:
    """File-name tag of an NΩ as typed: ``1/133`` → ``1_133``."""
    return text.replace("/", "_").replace(" ", "")


# --------------------------------------------------------------------------- monolith


def _add_monolith(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "monolith",
        help="analytic Π, K, μ of a homogeneous Flory–Rehner gel (Cauchy stresses)",
        description=(
            "Tabulate the exact 2D monolith: s(J) Cauchy mean stress, Π = −s, K = J ds/dJ, "
            "μ = 1, φ = J0/J with s(J0) = 0. Writes one CSV per NΩ and a figure."
        ),
    )
    parser.add_argument(
        "--n-omega", default="1/20,1/133,1/754", metavar="LIST",
        help="comma-separated NΩ values, fractions allowed (default: %(default)s)",
    )
    parser.add_argument("--chi", default="0", help="Flory χ parameter (default: %(default)s)")
    parser.add_argument(
        "--phi", default=None, metavar="LIST",
        help="comma-separated volume fractions φ in (0, J0) (default: 8 values per NΩ from "
        "1 to the φ where Π = 10 NkT)",
    )
    parser.add_argument(
        "--out", type=Path, default=Path("results/monolith"),
        help="output directory (default: %(default)s)",
    )
    parser.add_argument("--no-figure", action="store_true", help="do not write monolith.png")
    parser.set_defaults(run=_run_monolith)


_COLUMNS = ("phi", "J", "pressure", "K", "pressure_over_K", "mu")
_HEADINGS = ("φ", "J", "Π", "K", "Π/K", "μ")
_CSV_HEADER = "phi,J,Pi,K,Pi_over_K,mu"


def _run_monolith(args: argparse.Namespace) -> int:
    import numpy as np

    from hydrogel_dolfinx.monolith import free_swelling_ratio, monolith_table
    from hydrogel_dolfinx.plots.curves import phi_at_pressure

    n_omegas = _parse_list(args.n_omega, "--n-omega")
    try:
        chi = parse_fraction(args.chi)
    except ValueError as err:
        raise UsageError(f"--chi: {err}") from None
    for text, value in n_omegas:
        if not value > 0:
            raise UsageError(f"--n-omega: NΩ must be > 0, got {text!r}")
    phis = None if args.phi is None else [v for _, v in _parse_list(args.phi, "--phi")]

    # validate everything before writing anything
    plans = []
    for text, n_omega in n_omegas:
        try:
            j0 = free_swelling_ratio(n_omega, chi)
        except ValueError as err:
            raise UsageError(f"--n-omega/--chi: {err}") from None
        if phis is None:
            # Π = 10 NkT is about where the paper's packings stop; 8 rows keep the table short
            try:
                grid = np.linspace(1.0, phi_at_pressure(10.0, n_omega, chi), 8)
            except ValueError as err:
                raise UsageError(f"--phi: no default grid ({err}); give --phi") from None
        else:
            grid = np.asarray(phis)
            bad = grid[(grid <= 0) | (grid >= j0)]
            if bad.size:
                raise UsageError(
                    f"--phi: {bad[0]:g} is outside (0, J0) = (0, {j0:.6g}) for NΩ = {text}"
                    " (φ ≥ J0 would compress the gel to or below its dry volume)"
                )
        plans.append((text, n_omega, j0, grid))

    args.out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for text, n_omega, j0, grid in plans:
        table = monolith_table(n_omega, grid, chi)
        print(f"NΩ = {text} (χ = {chi:g}): J0 = {j0:.6g}")
        print("  ".join(f"{h:>12}" for h in _HEADINGS))
        for row in zip(*(table[c] for c in _COLUMNS), strict=True):
            print("  ".join(f"{v:>12.6g}" for v in row))
        print()
        path = args.out / f"monolith_{_file_tag(text)}.csv"
        # 17 significant digits round-trip a double, so the CSV is as exact as the table
        np.savetxt(
            path, np.column_stack([table[c] for c in _COLUMNS]), delimiter=",", fmt="%.17g",
            header=f"Cauchy monolith, d = 2, n_omega = {n_omega!r}, chi = {chi!r}, "
            f"J0 = {j0!r}\n{_CSV_HEADER}",
        )
        written.append(path)
    if not args.no_figure:
        from hydrogel_dolfinx.plots.curves import monolith_figure

        written.append(
            monolith_figure(args.out / "monolith.png", [v for _, v in n_omegas], chi=chi)
        )
    for path in written:
        print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------------- compress


def _model_options(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> None:
    """Every parameter of PackingConfig and CompressionControl, declared once there."""
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.parameters import add_options
    from hydrogel_dolfinx.protocols.stepping import CompressionControl

    add_options(parser.add_argument_group("packing (mesh, material, contact, solver)"),
                PackingConfig, skip)
    add_options(parser.add_argument_group("compression protocol"), CompressionControl, skip)
    parser.add_argument("--no-shear", action="store_true",
                        help="skip μ at every state (NaN in the mu_* columns): compression only")


def _add_compress(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "compress",
        help="compress a periodic bidisperse packing from free swelling to a target Π or φ",
        description=(
            "Quasi-static compression of n×n Flory–Rehner particles in a periodic square cell: "
            "affine steps of the cell and all nodes, each re-equilibrated with PETSc SNES. "
            "Writes compression.csv (a row per accepted state), run.json, checkpoint.npz and "
            "pressure_phi.png to --out; --resume continues an interrupted run or extends a "
            "finished one to a new target."
        ),
    )
    _model_options(parser)
    arg = parser.add_argument_group("output").add_argument
    arg("--out", type=Path, default=Path("results/compress"), help="output directory")
    arg("--snapshots", default="1.5,1.73,1.9,2.1",
        help="keep the first state past each of these φ in OUT/snapshots (comma list, "
             "'' for none)")
    arg("--fields", action="store_true",
        help="write every state (element pressure, particle) to OUT/fields/*.pvd for ParaView")
    arg("--resume", action="store_true",
        help="continue the run saved in --out (targets and max-steps may change)")
    arg("--from-snapshot", default=None, metavar="NAME",
        help="with --resume: continue from OUT/snapshots/NAME.npz instead of the checkpoint")
    arg("--quiet", action="store_true", help="no per-step lines (progress bar only)")
    arg("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(run=_run_compress)


def _parameters(args: argparse.Namespace):
    """(PackingConfig, CompressionControl) of the command line; UsageError names the option."""
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.parameters import ParameterError, option, values_from
    from hydrogel_dolfinx.protocols.stepping import CompressionControl

    try:
        config = PackingConfig(**values_from(args, PackingConfig))
        given = values_from(args, CompressionControl)
        if "target_phi" in given and "target_pressure" not in given:
            given["target_pressure"] = None  # φ alone is the target
        if args.no_shear:
            given["shear_eps"] = None
        control = CompressionControl(**given)
    except ParameterError as err:
        raise UsageError(f"{option(err.parameter)}: {err.detail}") from None
    return config, control


def _run_compress(args: argparse.Namespace) -> int:
    from mpi4py import MPI

    from hydrogel_dolfinx.parameters import ParameterError, option
    from hydrogel_dolfinx.protocols.compression import CompressionStopped, compress
    from hydrogel_dolfinx.storage.rundir import RunFileError

    config, control = _parameters(args)
    snapshots = [_number(v, "--snapshots") for v in args.snapshots.split(",") if v.strip()]
    comm = MPI.COMM_WORLD
    log = None if args.quiet else print
    try:
        rows = compress(config, control, args.out, resume=args.resume, comm=comm,
                        progress=not args.no_progress, log=log, snapshots=snapshots,
                        fields=args.fields, from_snapshot=args.from_snapshot)
    except ParameterError as err:  # a target the material cannot reach, found before work
        raise UsageError(f"{option(err.parameter)}: {err.detail}") from None
    except (ValueError, RunFileError) as err:  # --out/--resume conflicts, damaged run files
        raise UsageError(str(err)) from None
    except CompressionStopped as err:  # a result: say where, not a traceback
        if comm.rank == 0:
            print(f"{PROG}: {err} (the reason is in {args.out / 'run.json'}, the states "
                  f"reached, if any, in {args.out / 'compression.csv'})", file=sys.stderr)
        return 1
    if comm.rank == 0:
        from hydrogel_dolfinx.plots.curves import pressure_phi_figure

        figure = pressure_phi_figure(
            args.out / "pressure_phi.png",
            [{"n_omega": config.n_omega, "chi": config.chi, "label": f"N = {config.n**2}",
              "phi": [r["phi"] for r in rows], "pressure": [r["pressure"] for r in rows]}],
        )
        _print_pressure_table(rows)
        print(f"wrote {args.out / 'compression.csv'}, {args.out / 'run.json'}, {figure}")
    return 0


def _number(value: str | None, option: str) -> float | None:
    if value is None:
        return None
    try:
        return parse_fraction(value)
    except ValueError as err:
        raise UsageError(f"{option}: {err}") from None


def _print_pressure_table(rows: list[dict]) -> None:
    print(f"{'step':>5} {'φ':>8} {'Π':>9} {'Π mono':>9} {'Π/Π_mono−1':>11} {'contacts':>8}")
    for r in rows:
        mono = r["pressure_monolith"]
        rel = r["pressure"] / mono - 1.0 if mono > 0.05 else float("nan")
        print(f"{r['step']:>5d} {r['phi']:>8.4f} {r['pressure']:>9.4f} {mono:>9.4f} "
              f"{rel:>11.2%} {r['n_contacts']:>8d}")


# --------------------------------------------------------------------------- ensemble


def parse_seeds(text: str) -> list[int]:
    """``1-5`` or ``1,3,7``."""
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            return list(range(lo, hi + 1))
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--seeds: expected a range a-b or a list a,b,c, got {text!r}") from None


def _add_ensemble(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "ensemble",
        help="compression runs over seeds and NΩ; μ(Π) binned, the paper's main figure",
        description=(
            "One compression per (NΩ, seed), each in its own resumable run directory, with μ at "
            "every jammed state; then ensemble.csv (mean, standard error and count of μ per NΩ "
            "and Π bin) and shear_modulus.png (μ vs Π with the monolith, inset Π vs φ). Under "
            "mpiexec -n P the ranks form P/k groups (--ranks-per-run k) that take the members "
            "in turn. Defaults here: 36 particles to Π = 10 NkT (the paper's figure)."
        ),
    )
    _model_options(parser, skip=("n_omega", "seed"))
    parser.set_defaults(n="6", target_pressure="10")
    arg = parser.add_argument_group("ensemble").add_argument
    arg("--seeds", default="1-5", help="seed range a-b or list (default 1-5)")
    arg("--n-omega", default="1/20,1/133,1/754", metavar="LIST", help="NΩ values (comma list)")
    arg("--ranks-per-run", type=int, default=1, help="ranks of each run (divides the ranks)")
    arg("--part", default="0/1", metavar="I/M",
        help="run only the members j with j mod M = I (one job of a job array)")
    arg("--bin-width", type=float, default=1.0, help="Π bin width (NkT)")
    arg("--out", type=Path, default=Path("results/ensemble"))
    arg("--report-only", action="store_true", help="only bin and plot the runs in --out")
    parser.set_defaults(run=_run_ensemble)


def _part(text: str) -> tuple[int, int]:
    try:
        i, m = (int(v) for v in text.split("/"))
    except ValueError:
        raise UsageError(f"--part: expected I/M, got {text!r}") from None
    if not 0 <= i < m:
        raise UsageError(f"--part: I must lie in [0, M), got {text!r}")
    return i, m


def _run_ensemble(args: argparse.Namespace) -> int:
    from mpi4py import MPI

    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.parameters import ParameterError, option, values_from
    from hydrogel_dolfinx.protocols.ensemble import members, run_members

    seeds = parse_seeds(args.seeds)
    n_omegas = _parse_list(args.n_omega, "--n-omega")
    for t, v in n_omegas:
        if not v > 0:
            raise UsageError(f"--n-omega: NΩ must be > 0, got {t!r}")
    args.n_omega, args.seed = n_omegas[0][0], None
    _, control = _parameters(args)  # the first NΩ checked with the control
    if not args.bin_width > 0:
        raise UsageError("--bin-width: must be > 0")
    comm = MPI.COMM_WORLD
    if args.ranks_per_run < 1 or comm.size % args.ranks_per_run:
        raise UsageError(f"--ranks-per-run: must divide the {comm.size} ranks")
    given = values_from(args, PackingConfig)
    for text, value in n_omegas:  # each NΩ derives its own mesh: every one checked up front
        try:
            PackingConfig(**{**given, "n_omega": value})
        except ParameterError as err:
            raise UsageError(f"{option(err.parameter)} (with --n-omega {text}): "
                             f"{err.detail}") from None
    todo = members(given, n_omegas, seeds, args.out)
    if not args.report_only:
        run_members(todo, control, comm, args.ranks_per_run, _part(args.part),
                    say=lambda line: print(line, flush=True))
    if comm.rank != 0:
        return 0
    return _ensemble_report(args, [m.path for m in todo], control.target_pressure or 10.0)


def _ensemble_report(args, paths, target_pressure: float) -> int:
    import numpy as np

    from hydrogel_dolfinx.analysis.statistics import bin_by_pressure, load_run, write_binned
    from hydrogel_dolfinx.plots.curves import shear_modulus_figure

    runs = [load_run(p) for p in paths if (p / "compression.csv").exists()]
    if not runs:
        raise UsageError(f"--out: no runs found in {args.out}")
    edges = np.arange(0.0, target_pressure + args.bin_width, args.bin_width)
    binned = bin_by_pressure(runs, edges)
    table = write_binned(args.out / "ensemble.csv", binned)
    figure = shear_modulus_figure(
        args.out / "shear_modulus.png", binned,
        [{"n_omega": r["config"]["n_omega"], "phi": r["columns"]["phi"],
          "pressure": r["columns"]["pressure"]} for r in runs])
    print(f"{'NΩ':>8} {'Π bin':>11} {'μ mean':>8} {'± s.e.':>8} {'n':>4}")
    for b in binned:
        if b["count"]:
            print(f"{b['n_omega']:8.5f} {b['pressure_lo']:5.2f}–{b['pressure_hi']:<5.2f} "
                  f"{b['mean']:8.4f} {b['stderr']:8.4f} {b['count']:4d}")
    done = sum(r["status"] == "completed" for r in runs)
    print(f"{done}/{len(paths)} runs completed; wrote {table} and {figure}")
    return 0 if done == len(paths) else 1


# --------------------------------------------------------------------------- entry point

# one registration function per subcommand, in the order shown by --help
_SUBCOMMANDS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (
    _add_monolith,
    _add_compress,
    _add_ensemble,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Finite-element packings of 2D Flory–Rehner hydrogel particles "
        "(units: NkT = 1, dry small radius = 1; all stresses are Cauchy).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in _SUBCOMMANDS:
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit code (0 on success)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except UsageError as err:
        parser.error(str(err))  # prints "hydrogel-dolfinx: error: ..." and exits with 2


if __name__ == "__main__":
    sys.exit(main())
