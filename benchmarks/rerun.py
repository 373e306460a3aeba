"""Committed runs redone on this machine: does another CPU or ipctk build give the same results?

Each listed run of the contact-model campaign is run again with its own command
(``contact_models.VARIANTS``) in ``output/rerun/runs`` and set beside its committed record
(``benchmarks/data/contact_models.json``): the first state, the Newton iterations of the first
states, Π(φ) (the committed curve interpolated at the rerun's φ, Π ≥ 0.5), Π/Π_monolith − 1
over Π ≥ 0.5, and the mean μ (linear response) over Π = 3–10. A rerun follows its own Newton
path once round-off differs, so the states themselves are not compared one by one.

    python benchmarks/rerun.py [--runs NAME,...] [--collect-only]
    python benchmarks/rerun.py --report-only

Raw results: ``benchmarks/data/rerun.json`` (per rerun: the columns the comparison uses, the
ipctk version and whether the CPU has AVX-512).
"""

from __future__ import annotations

from pathlib import Path

import contact_models
import harness
import numpy as np
import runsets

NAME = "rerun"
OUT = harness.OUTPUT / NAME
RUNS = ("barrier_0.1_nomega1_20_seed2", "barrier_0.1_nomega1_133_seed1")
COLUMNS = ("phi", "pressure", "pressure_monolith", "mu_linear", "snes_iterations")


def _job(name: str) -> tuple[str, str, int]:
    """(variant, NΩ text, seed) of a campaign run name."""
    variant, rest = name.split("_nomega")
    n_omega, seed = rest.split("_seed")
    return variant, n_omega.replace("_", "/"), int(seed)


def _avx512() -> bool:
    text = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    return "avx512" in text


def run(args) -> None:
    from importlib.metadata import version

    from hydrogel_dolfinx.protocols.ensemble import launch

    names = args.runs.split(",") if args.runs else list(RUNS)
    data = harness.read_data(NAME, required=False) or {"runs": {}}
    paths = []
    for name in names:
        variant, n_omega, seed = _job(name)
        path = OUT / "runs" / name
        if not args.collect_only:
            launch(OUT / "runs", contact_models.N_SIDE, n_omega, seed, contact_models.TARGET,
                   name=name, extra=contact_models.command(variant))
        paths.append(path)
    harness.check_runs(paths)
    for name, path in zip(names, paths, strict=True):
        data["runs"][name] = {**runsets.collect(path, COLUMNS), "ipctk": version("ipctk"),
                              "avx512": _avx512()}
    harness.write_data(NAME, data)


def _columns(record: dict) -> dict[str, np.ndarray]:
    return {k: np.array([harness.num(v) for v in record["columns"][k]]) for k in COLUMNS}


def _summary(c: dict[str, np.ndarray]) -> tuple[float, float]:
    """(mean Π/Π_monolith − 1 over Π ≥ 0.5, mean μ over 3 ≤ Π < 10)."""
    p = c["pressure"]
    dev = p[p >= 0.5] / c["pressure_monolith"][p >= 0.5] - 1.0
    mu = c["mu_linear"][(p >= 3.0) & (p < 10.0)]
    return float(np.mean(dev)), float(np.nanmean(mu))


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    committed = harness.read_data("contact_models")["runs"]
    rows = []
    for name, rec in data["runs"].items():
        new, old = _columns(rec), _columns(committed[name])
        first = abs(new["pressure"][0] / old["pressure"][0] - 1.0)
        inside = (new["phi"] > old["phi"][0]) & (new["phi"] < old["phi"][-1]) \
            & (new["pressure"] >= 0.5)
        curve = np.interp(new["phi"][inside], old["phi"], old["pressure"])
        gap = float(np.max(np.abs(new["pressure"][inside] / curve - 1.0)))
        (d_old, mu_old), (d_new, mu_new) = _summary(old), _summary(new)
        its = lambda c: ", ".join(f"{v:.0f}" for v in c["snes_iterations"][:4])  # noqa: E731
        rows.append([name, f"{rec['ipctk']}{' (AVX-512)' if rec['avx512'] else ' (no AVX-512)'}",
                     f"{len(old['phi'])}; {len(new['phi'])}", f"{first:.1e}",
                     f"{its(old)}; {its(new)}", f"{100 * gap:.2f} % ({inside.sum()} states)",
                     f"{100 * d_old:+.2f} %; {100 * d_new:+.2f} %",
                     f"{mu_old:.4f}; {mu_new:.4f} ({100 * (mu_new / mu_old - 1):+.2f} %)"])
    here = harness.machine_line(data["machine"])
    lines = [f"Runs of the contact-model campaign redone here ({here}; committed; rerun). "
             "Π of the first state, then Newton iterations of the first four states; Π(φ): "
             "largest relative distance of the rerun's Π from the committed curve "
             "interpolated at its φ (Π ≥ 0.5; linear between states, so part of it is "
             "interpolation error).", "",
             *harness.table(["run", "ipctk of the rerun", "states", "first Π, rel. diff.",
                             "iterations", "Π(φ) distance", "Π/Π_monolith − 1 (Π ≥ 0.5)",
                             "mean μ, Π = 3–10"], rows), ""]
    return [harness.write_report(OUT / f"{NAME}.md", lines, force=args.force)]


def options(p) -> None:
    p.add_argument("--runs", default="", help="campaign run names (default: %(default)s → "
                   + ", ".join(RUNS) + ")")
    p.add_argument("--collect-only", action="store_true",
                   help="launch nothing: collect the reruns in output/rerun/runs")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
