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

Raw results: ``benchmarks/data/hard_cases.json`` (per run: status, steps, largest Π and φ,
SNES iterations, negative eigenvalues, wall time, λ₁/λ₂ of the last state); the run also
draws the two core–shell maps, which need the states (``core_shell_*.png``).
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np

NAME = "hard_cases"
OUT = harness.OUTPUT / NAME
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
    "core_shell": ("1/754", 10.0, ["--core-particles", "4", "--core-radius", "0.5",
                                   "--core-n-omega", "1/20"],
                   "particle 4: NΩ = 1/20 core (half the dry radius) in an NΩ = 1/754 shell"),
}
# h -> (run name, --contact-range as the run was started: R/h with R = 0.6); h = 0.1 is
# pressure_1_20, where R = 0.6 is the default
REFINEMENT = {0.14: ("refine_h0.14", "4.285714285714286"), 0.1: ("pressure_1_20", None),
              0.07: ("refine_h0.07", "8.5714285714"), 0.05: ("refine_h0.05", "11.999999999999998")}
RANGE = 0.6




def launch_all() -> list[Path]:
    from hydrogel_dolfinx.protocols.ensemble import launch

    paths = []
    for name, (n_omega, target, extra, _) in CASES.items():
        paths.append(launch(OUT / "runs", N_SIDE, n_omega, 1, target, name=name,
                            extra=["--resolution", "coarse", *extra, "--snapshots", ""]))
    for h, (name, ratio) in REFINEMENT.items():
        if name not in CASES:
            paths.append(launch(OUT / "runs", N_SIDE, "1/20", 1, 30.0, name=name, extra=[
                "--surface-spacing", repr(h), "--contact-range", ratio, "--snapshots", ""]))
    harness.check_runs(paths)
    return paths


def summary(path: Path) -> dict:
    """What both tables report of one run; the largest λ₁/λ₂ over the cells of its last
    state comes from its checkpoint."""
    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.statistics import load_run
    from hydrogel_dolfinx.model import PackingModel

    run = load_run(path)
    c = run["columns"]
    model = PackingModel.from_run(path, comm=MPI.COMM_SELF)
    return {"status": run["status"], "steps": int(c["pressure"].size),
            "pressure": float(np.nanmax(c["pressure"])), "phi": float(np.nanmax(c["phi"])),
            "max_snes_iterations": int(np.nanmax(c["snes_iterations"])),
            "negative_eigenvalues": int(np.nanmax(c["negative_eigenvalues"])),
            "wall_s": run["info"].get("wall_s"),
            "max_stretch_ratio": model.probe.max_stretch_ratio(),
            "n_rattlers": run["info"].get("jamming", {}).get("n_rattlers")}


def strong_shear(path: Path) -> dict:
    """μ by the strain step at ε = 1e-4 and 1e-2 on the final state of a run."""
    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.shear import PackingStrain, shear_modulus_step
    from hydrogel_dolfinx.model import PackingModel

    model = PackingModel.from_run(path, comm=MPI.COMM_SELF)
    out = {}
    for eps in (1e-4, 1e-2):
        try:
            r = shear_modulus_step(PackingStrain(model), eps)
            out[f"{eps:g}"] = {"mu": r.mu, "iterations": r.iterations}
        except RuntimeError as err:
            out[f"{eps:g}"] = {"mu": None, "error": str(err)}
    return out


def core_shell_figures() -> list[Path]:
    """Element pressure of the core–shell packing at free swelling and at its last state."""
    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.state import analyse_state
    from hydrogel_dolfinx.analysis.statistics import load_run
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.plots.maps import pressure_map

    path = OUT / "runs" / "core_shell"
    free = PackingModel(PackingConfig.from_dict(load_run(path)["config"]), MPI.COMM_SELF)
    last = PackingModel.from_run(path, comm=MPI.COMM_SELF)
    figures = []
    for name, model in (("free", free), ("last", last)):
        if not model.equilibrate().converged:
            raise harness.HarnessError(f"core_shell {name} state: solve not converged")
        figures.append(pressure_map(analyse_state(model), OUT / f"core_shell_{name}.png"))
    return figures


def run(args) -> None:
    paths = {p.name: p for p in launch_all()}
    harness.write_data(NAME, {
        "n_side": N_SIDE, "range": RANGE, "runs": {k: summary(p) for k, p in paths.items()},
        "shear": strong_shear(paths["steps_4x"])})
    for path in core_shell_figures():
        print(harness.relative(path))


def _case_row(name: str, what: str, r: dict) -> list:
    if name.startswith("pressure"):
        verdict = ", ".join(f"Π = {lvl:g}: {'pass' if r['pressure'] >= lvl else 'FAIL'}"
                            for lvl in (10, 20, 30))
    else:
        verdict = "pass" if r["status"] == "completed" else "FAIL"
    if name == "rattlers":
        rattlers = "?" if r.get("n_rattlers") is None else r["n_rattlers"]
        verdict += f" ({rattlers} rattlers at jamming)"
    return [name, what, r["status"], r["steps"], f"{r['pressure']:.3g}", f"{r['phi']:.4f}",
            r["max_snes_iterations"], r["negative_eigenvalues"],
            f"{harness.num(r['wall_s']):.0f}", f"{r['max_stretch_ratio']:.2f}", verdict]


def report(args) -> list:
    data = harness.read_data(NAME)
    runs, rng = data["runs"], data["range"]
    rows = [_case_row(name, what, runs[name]) if name in runs else [name, what, "not run",
            *[""] * 8] for name, (*_, what) in CASES.items()]
    s4, s2 = data["shear"]["0.0001"], data["shear"]["0.01"]
    ok = s2["mu"] is not None
    rows.append(["shear_eps_1e-2", "strain step ε = 1e-2 on the last steps_4x state",
                 "converged" if ok else "failed", "", "", "", s2.get("iterations", ""), "", "",
                 "", f"μ(1e-2) = {harness.num(s2['mu']):.4f} vs μ(1e-4) = "
                 f"{harness.num(s4['mu']):.4f} ({'pass' if ok else 'FAIL'})"])
    refined = []
    for h, (name, _) in REFINEMENT.items():
        r = runs.get(name)
        refined.append([f"{h:g}", f"{rng / h:.3g}", "not run", "", "", "", ""] if r is None
                       else [f"{h:g}", f"{rng / h:.3g}", r["status"], f"{r['pressure']:.3g}",
                             f"{r['phi']:.4f}", f"{r['max_stretch_ratio']:.2f}",
                             f"{harness.num(r['wall_s']):.0f}"])
    lines = [f"N = {data['n_side'] ** 2}, seed 1; machine {data['machine']['node']}.", "",
             *harness.table(["case", "tests", "status", "steps", "Π reached", "φ reached",
                             "max SNES its", "neg. eigenvalues", "wall (s)", "max λ₁/λ₂",
                             "result"], rows), "",
             f"Where the branch ends under refinement (NΩ = 1/20, R = {rng:g} fixed; "
             "λ₁/λ₂ of the last state):", "",
             *harness.table(["h", "R/h", "status", "Π reached", "φ reached", "max λ₁/λ₂",
                             "wall (s)"], refined)]
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force)]


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report))
