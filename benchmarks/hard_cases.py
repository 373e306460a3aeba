"""Hard cases of the packing engine, each a pass/fail row with its figures.

Small packings (N = 9, coarse resolution h = 0.1 unless stated) so that the whole table runs in
minutes; every run is a ``hydrogel-dolfinx compress`` process (resumable, skipped when done):

* high pressure: Π = 10, 20, 30 NkT for NΩ = 1/20, 1/133, 1/754 — one run per NΩ to
  Π = 30; the row passes at the levels the run reaches without a failed step;
* large clearance: free-swollen particles 10 cut-offs apart at the start (default 3);
* rattlers: size ratio 2 (default 1.4), so small particles can end up caged, not loaded;
* large steps: initial and largest compression step and pressure cap 4× the default;
* χ = 0.5 (NΩ = 1/133): a poorer solvent, J0 = 4.15 instead of 8.99;
* a strong shear step, ε = 1e-2, on the final state of the large-step run (NΩ = 1/133,
  Π ≈ 6.5 NkT), against ε = 1e-4;
* where the branch ends under refinement: NΩ = 1/20 to Π = 30 at the same contact range
  R = 0.6 with h = 0.14, 0.1, 0.07, 0.05, each with the largest principal-stretch ratio
  λ₁/λ₂ of its last state. A solver defect would go away with refinement; an instability of
  the model's surfaces, which the mesh only delays, comes earlier.

* a core–shell particle: the centre particle of the 3 × 3 grid has a core of half its dry
  radius with NΩ = 1/20 in a shell of NΩ = 1/754 (the rest of the packing), to Π = 10 NkT.

    python benchmarks/hard_cases.py [--report-only]
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import argparse
import functools
import platform
from pathlib import Path

import numpy as np
from mpi4py import MPI

from hydrogel_dolfinx.analysis.shear import PackingStrain, shear_modulus_step
from hydrogel_dolfinx.analysis.statistics import load_run
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.protocols.ensemble import launch

OUT = Path("benchmarks/output/hard_cases")
N_SIDE = 3

CASES = {
    # name: (n_omega, target Π, extra CLI options, what it tests)
    "pressure_1_20": ("1/20", 30.0, [], "Π up to 30, NΩ = 1/20 (J → 1)"),
    "pressure_1_133": ("1/133", 30.0, [], "Π up to 30, NΩ = 1/133"),
    "pressure_1_754": ("1/754", 30.0, [], "Π up to 30, NΩ = 1/754"),
    "clearance_10": ("1/133", 4.0, ["--clearance", "10"], "first contact from clearance 10 rc"),
    "rattlers": ("1/133", 4.0, ["--ratio", "2.0"], "size ratio 2: rattlers"),
    "steps_4x": ("1/133", 6.0, ["--step", "0.04", "--max-step", "0.2",
                                "--max-pressure-step", "2.0"], "steps 4× the default"),
    "chi_0.5": ("1/133", 4.0, ["--chi", "0.5"], "χ = 0.5"),
    "core_shell": ("1/754", 10.0, ["--core-shell", "4", "--core-radius", "0.5",
                                   "--core-n-omega", "1/20"],
                   "particle 4: NΩ = 1/20 core (half the dry radius) in an NΩ = 1/754 shell"),
}
# h -> (run name, --contact-range as the run was started: R/h with R = 0.6); h = 0.1 is
# pressure_1_20, where R = 0.6 is the default
REFINEMENT = {0.14: ("refine_h0.14", "4.285714285714286"), 0.1: ("pressure_1_20", None),
              0.07: ("refine_h0.07", "8.5714285714"), 0.05: ("refine_h0.05", "11.999999999999998")}
RANGE = 0.6


def run_all() -> None:
    for name, (n_omega, target, extra, _) in CASES.items():
        launch(OUT / "runs", N_SIDE, n_omega, 1, target,
               extra=["--resolution", "coarse", *extra, "--snapshots", ""], name=name)
    for h, (name, ratio) in REFINEMENT.items():
        if name not in CASES:
            launch(OUT / "runs", N_SIDE, "1/20", 1, 30.0, name=name, extra=[
                "--surface-spacing", repr(h), "--contact-range", ratio, "--snapshots", ""])


@functools.cache
def summary(path: Path) -> dict:
    """What both tables report of one run; the largest λ₁/λ₂ over the cells of its last
    state comes from its checkpoint (cached: pressure_1_20 is in both tables)."""
    run = load_run(path)
    c = run["columns"]
    model = PackingModel.from_run(path, comm=MPI.COMM_SELF)
    return {"run": run, "steps": c["pressure"].size, "pressure": float(np.nanmax(c["pressure"])),
            "phi": float(np.nanmax(c["phi"])), "wall": run["info"].get("wall_s", float("nan")),
            "stretch": model.probe.max_stretch_ratio()}


def strong_shear(path: Path) -> dict:
    """μ by the strain step at ε = 1e-2 and 1e-4 on the final state of a run."""
    model = PackingModel.from_run(path, comm=MPI.COMM_SELF)
    out = {}
    for eps in (1e-4, 1e-2):
        try:
            r = shear_modulus_step(PackingStrain(model), eps)
            out[eps] = (r.mu, r.iterations)
        except RuntimeError as err:
            out[eps] = (float("nan"), str(err))
    return out


def report() -> Path:
    lines = [f"N = {N_SIDE ** 2}, seed 1; machine {platform.node()}.", "",
             "| case | tests | status | steps | Π reached | φ reached | max SNES its | "
             "neg. eigenvalues | wall (s) | max λ₁/λ₂ | result |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, (_, _, _, what) in CASES.items():
        path = OUT / "runs" / name
        if not (path / "compression.csv").exists():
            lines.append(f"| {name} | {what} | not run | | | | | | | | |")
            continue
        r = summary(path)
        run, c, reached = r["run"], r["run"]["columns"], r["pressure"]
        if name.startswith("pressure"):
            verdict = ", ".join(f"Π = {lvl:g}: {'pass' if reached >= lvl else 'FAIL'}"
                                for lvl in (10, 20, 30))
        else:
            verdict = "pass" if run["status"] == "completed" else "FAIL"
        extra = ""
        if name == "rattlers":
            jam = run["info"].get("jamming", {})
            extra = f" ({jam.get('n_rattlers', '?')} rattlers at jamming)"
        lines.append(
            f"| {name} | {what} | {run['status']} | {r['steps']} | {reached:.3g} | "
            f"{r['phi']:.4f} | {int(np.nanmax(c['snes_iterations']))} | "
            f"{int(np.nanmax(c['negative_eigenvalues']))} | {r['wall']:.0f} | "
            f"{r['stretch']:.2f} | {verdict}{extra} |")
    base = OUT / "runs" / "steps_4x"
    if (base / "checkpoint.npz").exists():
        s = strong_shear(base)
        (mu4, _), (mu2, it2) = s[1e-4], s[1e-2]
        ok = np.isfinite(mu2)
        lines.append(f"| shear_eps_1e-2 | strain step ε = 1e-2 on the last steps_4x state | "
                     f"{'converged' if ok else 'failed'} | | | | {it2} | | | | μ(1e-2) = "
                     f"{mu2:.4f} vs μ(1e-4) = {mu4:.4f} ({'pass' if ok else 'FAIL'}) |")
    lines += ["", f"Where the branch ends under refinement (NΩ = 1/20, R = {RANGE:g} fixed; "
              "λ₁/λ₂ of the last state):", "",
              "| h | R/h | status | Π reached | φ reached | max λ₁/λ₂ | wall (s) |",
              "|---|---|---|---|---|---|---|"]
    for h, (name, _) in REFINEMENT.items():
        path = OUT / "runs" / name
        if not (path / "compression.csv").exists():
            lines.append(f"| {h:g} | {RANGE / h:.3g} | not run | | | | |")
            continue
        r = summary(path)
        lines.append(f"| {h:g} | {RANGE / h:.3g} | {r['run']['status']} | {r['pressure']:.3g} | "
                     f"{r['phi']:.4f} | {r['stretch']:.2f} | {r['wall']:.0f} |")
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "hard_cases.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def core_shell_figures() -> list[Path]:
    """Element pressure of the core–shell packing at free swelling and at its last state."""
    from hydrogel_dolfinx.analysis.state import analyse_state
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.plots.maps import pressure_map

    path = OUT / "runs" / "core_shell"
    if not (path / "checkpoint.npz").exists():
        return []
    free = PackingModel(PackingConfig.from_dict(load_run(path)["config"]), MPI.COMM_SELF)
    last = PackingModel.from_run(path, comm=MPI.COMM_SELF)
    figures = []
    for name, model in (("free", free), ("last", last)):
        result = model.equilibrate()
        if not result.converged:
            raise RuntimeError(f"core_shell {name} state: solve not converged")
        figures.append(pressure_map(analyse_state(model), OUT / f"core_shell_{name}.png"))
    return figures


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args(argv)
    if not a.report_only:
        run_all()
    print(report())
    for figure in core_shell_figures():
        print(figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
