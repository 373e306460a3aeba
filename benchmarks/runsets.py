"""Sets of compression runs as benchmarks keep them: per-run columns, μ(Π) bins over the
tangent states, values at a given Π, and the facet numbers of a snapshot.

A run is kept as a dict with ``status``, ``wall_s``, ``dofs`` and ``columns`` (per-state
lists, JSON-ready) plus whatever labels the benchmark adds (variant, NΩ, seed), so that a
report is made from the data file alone.
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np

FACET_KEYS = ("phi", "pressure", "n_fit", "slip_A", "strain_B_vertex", "delaunay_std")


def collect(path: Path, columns, **labels) -> dict:
    """The kept record of the run in ``path``: ``labels``, status, wall time, dofs and the
    listed columns."""
    from hydrogel_dolfinx.analysis.statistics import load_run

    r = load_run(path)
    cols = r["columns"]
    return {**labels, "status": r["status"], "wall_s": r["info"].get("wall_s"),
            "dofs": r["info"].get("mesh", {}).get("dofs"),
            "columns": {k: cols[k].tolist() for k in columns if k in cols}}


def facet_summary(path: Path, state: Path) -> dict:
    """Slip A, facet strain B (between network vertices) and the Delaunay spread of one
    snapshot (one shear step ε = 1e-4), if it is a tangent state; else ``tangent: False``.
    A sheared state that does not converge gives no numbers (``failed``: the reason)."""
    import json

    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.state import analyse_state, summary
    from hydrogel_dolfinx.model import PackingModel

    with np.load(state) as f:
        row = json.loads(str(f["row"]))
    if not harness.is_tangent(row):
        return {"tangent": False}
    model = PackingModel.from_run(path, state=state, comm=MPI.COMM_SELF)
    try:
        s = summary(analyse_state(model, 1e-4))
    except RuntimeError as err:  # never a number from an unconverged state
        return {"tangent": True, "failed": str(err)}
    finally:
        model.close()
    return {"tangent": True, **{k: s[k] for k in FACET_KEYS}}


def add_facet_summaries(name: str, data: dict, paths) -> None:
    """:func:`facet_summary` of every snapshot of the runs in ``paths`` not yet in
    ``data["facets"]``, the data file ``name`` rewritten after each (a long stage)."""
    facets = data.setdefault("facets", {})
    for path in paths:
        for state in sorted((Path(path) / "snapshots").glob("*.npz")):
            key = f"{Path(path).name}/{state.stem}"
            if key not in facets:
                facets[key] = facet_summary(path, state)
                harness.write_data(name, data)


def with_rows(runs: list[dict]) -> list[dict]:
    """The runs that have states (one that failed at its first state has none)."""
    return [r for r in runs if r["columns"].get("pressure")]


def arrays(run: dict) -> dict[str, np.ndarray]:
    return {k: np.array([harness.num(v) for v in c]) for k, c in run["columns"].items()}


def states(runs: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(Π, value) of the tangent states of ``runs`` (for ``mu_linear``) or of all states
    where the value is finite."""
    P, V = [], []
    for r in with_rows(runs):
        c = arrays(r)
        keep = harness.tangent(c["mu_linear"], c["mu_step"]) if key == "mu_linear" else \
            np.isfinite(c[key])
        P.append(c["pressure"][keep])
        V.append(c[key][keep])
    return (np.concatenate(P), np.concatenate(V)) if P else (np.zeros(0), np.zeros(0))


def binned(runs: list[dict], key: str, edges: np.ndarray) -> list[tuple[float, float, int]]:
    """Per Π bin ``[lo, hi)``: mean, standard error and count of ``key`` over the states."""
    P, V = states(runs, key)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        v = V[(P >= lo) & (P < hi)]
        se = float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else float("nan")
        out.append((float(v.mean()) if v.size else float("nan"), se, int(v.size)))
    return out


def at_pressure(run: dict, key: str, target: float) -> float:
    """``key`` at Π = ``target`` (linear in Π between the two states around it; nan for a
    run that stopped short of it)."""
    if not with_rows([run]):
        return float("nan")
    c = arrays(run)
    P, V = c["pressure"], c[key]
    if P.max() < target:
        return float("nan")
    i = int(np.argmax(P >= target))
    if i == 0:
        return float(V[0])
    t = (target - P[i - 1]) / (P[i] - P[i - 1])
    return float(V[i - 1] + t * (V[i] - V[i - 1]))


def cost(runs: list[dict]) -> tuple[float, float]:
    """(Newton iterations per accepted step, mean wall seconds per run) of ``runs``."""
    its, steps, walls = 0.0, 0, []
    for r in with_rows(runs):
        n = arrays(r)["snes_iterations"]
        its += n[1:].sum()
        steps += max(n.size - 1, 0)
        walls.append(harness.num(r["wall_s"]))
    return its / max(steps, 1), float(np.nanmean(walls)) if walls else float("nan")
