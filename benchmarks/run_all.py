"""Run every registered benchmark, then write ``benchmarks/RESULTS.md`` from their reports.

    python benchmarks/run_all.py                  # measure what is missing (resumable), report
    python benchmarks/run_all.py --report-only    # every report from benchmarks/data alone
    python benchmarks/run_all.py --only savings,hard_cases

Each benchmark is its own script (``benchmarks/<name>.py``, also run on its own): ``run``
stores its compact raw results in ``benchmarks/data/<name>.json`` (committed) and ``report``
makes ``benchmarks/output/<name>/`` from that file alone. Every script runs as a child
process; one that fails (non-zero exit) is listed at the end and the runner exits 1 without
rewriting RESULTS.md, so a failing benchmark never passes silently.

A benchmark whose earlier report survives only in ``benchmarks/archive/`` (measured by an
earlier version, raw results not kept) has no data file until it is measured again: with
``--report-only`` it is skipped and RESULTS.md links its archive. For any other benchmark a
missing data file is a failure.

Not registered, because they report on run folders the user makes (``results/...``), not on
runs of their own: ``compression_sweep.py`` (sweeps over N, NΩ and seeds),
``compression_timing.py`` (time per step of such runs) and ``pressure_phi_runs.py`` (the
README's Π(φ) figure).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from dataclasses import dataclass

import harness


@dataclass(frozen=True)
class Benchmark:
    name: str  # the script benchmarks/<name>.py, its data file and output folder
    title: str
    reports: tuple[str, ...]  # markdown under output/<name>/, in RESULTS.md in this order
    figures: tuple[str, ...] = ()
    archived: tuple[str, ...] = ()  # files under archive/: an earlier version's report
    data: str = ""  # the data file it reports on, when not its own (a derived report)

    def has_data(self) -> bool:
        return harness.data_path(self.data or self.name).exists()


# in the order they run: savings quotes resolution's data, resolution_ensemble reuses the
# runs of resolution and fixed_packing, facet_statistics the ensemble's snapshots,
# branch_end its failed runs, ensemble_barrier sets its runs beside the node-pair ensemble's
# and contact_models', roundoff compares runs with both ensembles' and high_pressure's,
# fixed_barrier the snapshots of contact_models (mu_certificate its data, newton_budget its
# node-pair runs as the reference), paper_solver the runs of paper_definitions
BENCHMARKS = (
    Benchmark("solvers", "Solvers side by side", ("solvers.md",), ("solvers.png",)),
    Benchmark("resolution", "Resolution and contact parameters", ("resolution.md",),
              ("resolution.png",), ("resolution.md", "resolution.png")),
    Benchmark("fixed_packing", "Discretisation error at a fixed packing", ("fixed_packing.md",),
              ("fixed_packing.png",), ("fixed_packing.md", "fixed_packing.png")),
    Benchmark("resolution_ensemble", "Ensemble μ(Π) against the mesh",
              ("resolution_ensemble.md",), ("resolution_ensemble.png",),
              ("resolution_ensemble.md", "resolution_ensemble.png")),
    Benchmark("fixed_range", "Discretisation error at a fixed contact law (sets the presets)",
              ("fixed_range.md",), ("fixed_range.png",), ("fixed_range.md", "fixed_range.png")),
    Benchmark("savings", "What each saving buys", ("savings.md",)),
    Benchmark("scaling", "Scaling with N and MPI ranks", ("scaling.md",), ("scaling.png",),
              ("scaling.md", "scaling.png")),
    Benchmark("hard_cases", "Hard cases", ("hard_cases.md",),
              ("core_shell_free.png", "core_shell_last.png")),
    Benchmark("ensemble_statistics", "Ensemble statistics, N = 36", ("ensemble_N36.md",),
              ("shear_modulus_N36.png",), ("ensemble_N36.md",)),
    Benchmark("branch_end", "Where and why a node-pair branch ends, and what its end costs",
              ("branch_end.md",)),
    Benchmark("facet_statistics", "Facet kinematics and local pressure",
              ("facet_statistics.md",), (), ("facet_statistics.md", "facet_statistics.csv")),
    Benchmark("profile", "Where the time of a compression goes", ("profile.md",)),
    Benchmark("mumps_analysis", "MUMPS: sequential against parallel analysis, 1 and 2 ranks",
              ("mumps_analysis.md",)),
    Benchmark("engine", "The engine before and after the speed work", ("engine.md",)),
    Benchmark("contact_models", "Contact models: the barrier as d̂ → 0 beside node pairs",
              ("contact_models.md",), ("contact_models.png", "skin_free.png")),
    Benchmark("ensemble_barrier", "Ensemble statistics, N = 36, with the smooth barrier",
              ("ensemble_barrier_N36.md",), ("mu_contact_N36.png",)),
    Benchmark("newton_budget", "The Newton budget on a node-pair ensemble",
              ("newton_budget.md",)),
    Benchmark("roundoff", "Round-off in the solver: plain against resolved", ("roundoff.md",)),
    Benchmark("newton_trace", "Where a compression step's Newton iterations go",
              ("newton_trace.md",), ("newton_trace.png",)),
    Benchmark("step_variants", "Four changes to the Newton step at low pressure",
              ("step_variants.md",)),
    Benchmark("rerun", "Campaign runs redone on another CPU and ipctk build", ("rerun.md",)),
    Benchmark("mu_certificate", "Which states need μ's strain step", ("mu_certificate.md",),
              data="contact_models"),
    Benchmark("high_pressure", "High pressure with the barrier contacts", ("high_pressure.md",),
              ("crease.png", "distortion.png")),
    Benchmark("fixed_barrier", "Barrier μ at fixed states: d̂ and h", ("fixed_barrier.md",)),
    Benchmark("facet_partners", "The barrier's facet partner rule", ("facet_partners.md",)),
    Benchmark("contact_friction", "Friction of the discretised contact laws",
              ("contact_friction.md",), ("contact_friction.png", "contact_friction_curved.png")),
    Benchmark("paper_definitions", "The paper's slip, facet strain and centroid strain, "
              "read every way", ("paper_definitions.md",), ("paper_definitions.png",)),
    Benchmark("paper_solver", "The paper's solver: gradient descent stopped early",
              ("paper_solver.md",), ("paper_solver.png",)),
    Benchmark("paper_settings", "The paper's contact settings (R = 6h, V0)",
              ("paper_settings.md",), ("paper_settings.png",)),
)
# archived reports of runs made outside the harness (tools over the user's run folders)
OTHER_ARCHIVES = (
    ("Compression runs: measured results", "RESULTS_compression.md"),
    ("Time per compression step", "TIMING.md"),
    ("Time per compression step, without μ", "TIMING_no_shear.md"),
)
HEADER = ("Generated by `python benchmarks/run_all.py` from the raw results in "
          "`benchmarks/data/` (`--report-only` regenerates every section from them alone); "
          "each section names the machine it was measured on. Numbers are measured, never "
          "edited by hand. Runs sharing the two cores with other jobs are slower in absolute "
          "terms; ratios within one table were measured under the same load.")


def run_one(b: Benchmark, report_only: bool, force: bool) -> str | None:
    """Run one benchmark's script; the reason it failed, or None."""
    cmd = [sys.executable, str(harness.HERE / f"{b.name}.py")]
    cmd += ["--report-only"] if report_only else []
    cmd += ["--force"] if force else []
    print(f"== {b.name}{' (report only)' if report_only else ''}", flush=True)
    rc = subprocess.run(cmd, cwd=harness.ROOT).returncode
    return None if rc == 0 else f"{b.name}: `{' '.join(cmd[1:])}` exited {rc}"


_LINK = re.compile(r"(\]\()([^)\s:#/][^)\s:]*)(\))")


def relink(text: str, prefix: str) -> str:
    """A report's relative links (written beside it) made relative to RESULTS.md."""
    return _LINK.sub(lambda m: m.group(1) + prefix + m.group(2) + m.group(3), text)


def results_lines(benchmarks) -> list[str]:
    """RESULTS.md: every benchmark with data, its reports and figures; then the archives."""
    lines = ["# Benchmarks", "", HEADER, ""]
    for b in benchmarks:
        if not b.has_data():
            continue
        lines += [f"## {b.title}", ""]
        texts = [relink((harness.OUTPUT / b.name / r).read_text().rstrip(), f"output/{b.name}/")
                 for r in b.reports]
        lines += [line for text in texts for line in (text, "")]
        lines += [f"![{b.title}: {f}](output/{b.name}/{f})\n" for f in b.figures
                  if (harness.OUTPUT / b.name / f).exists()
                  and not any(f"(output/{b.name}/{f})" in text for text in texts)]
    lines += ["## Archived reports", "",
              "Measured by earlier versions whose raw results were not kept, so they cannot "
              "be regenerated; each says on its first line which command measures it anew.", ""]
    for b in benchmarks:
        if b.archived:
            links = ", ".join(f"[{f}](archive/{f})" for f in b.archived)
            lines.append(f"- {b.title} (`python benchmarks/{b.name}.py`): {links}")
    lines += [f"- {title}: [{f}](archive/{f})" for title, f in OTHER_ARCHIVES]
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--report-only", action="store_true",
                   help="regenerate every report from benchmarks/data (measure nothing)")
    p.add_argument("--force", action="store_true",
                   help="let reports (and RESULTS.md) lose rows or sections")
    p.add_argument("--only", default="", help="comma list of benchmarks (default: all)")
    a = p.parse_args(argv)
    names = [n for n in a.only.split(",") if n]
    unknown = sorted(set(names) - {b.name for b in BENCHMARKS})
    if unknown:
        p.error(f"--only: unknown {unknown}; choose from {[b.name for b in BENCHMARKS]}")
    failures = []
    for b in BENCHMARKS:
        if names and b.name not in names:
            continue
        if a.report_only and b.archived and not b.has_data():
            print(f"== {b.name}: no data yet (earlier report archived), skipped", flush=True)
            continue
        failure = run_one(b, a.report_only, a.force)
        if failure:
            failures.append(failure)
    if failures:
        print("\nFAILED (RESULTS.md left as it was):\n  " + "\n  ".join(failures),
              file=sys.stderr)
        return 1
    try:
        path = harness.write_report(harness.HERE / "RESULTS.md", results_lines(BENCHMARKS),
                                    a.force)
    except harness.HarnessError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(harness.relative(path))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
