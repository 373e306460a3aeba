"""Statistics over compression runs: which states are tangent, μ binned in Π (pure numpy).

:func:`bin_by_pressure` reduces the runs' tables to mean, standard error and count of μ per
NΩ and Π bin — the data of the μ(Π) figure — over the *tangent* states only
(:func:`tangent_states`).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["bin_by_pressure", "load_run", "tangent_states", "write_binned"]


def load_run(path: Path) -> dict:
    """run.json and the compression table of one run, columns as float arrays."""
    info = json.loads((Path(path) / "run.json").read_text())
    table = Path(path) / "compression.csv"
    rows = []  # a run that failed at its first state has no table
    if table.exists():
        with open(table) as f:
            rows = list(csv.DictReader(f))
    columns = {k: np.array([float(r[k]) if r.get(k, "") != "" else np.nan for r in rows])
               for k in (rows[0] if rows else {})}
    cfg = info["parameters"]["config"]
    return {"info": info, "config": cfg, "columns": columns, "status": info.get("status")}


def tangent_states(columns: dict, agree: float = 0.05) -> np.ndarray:
    """States where μ is a tangent modulus: both routes finite and within ``agree`` (relative)
    of each other. Near a fold of the equilibrium branch the ε-step can set off a
    rearrangement (its μ then measures that event) and the linear response diverges; those
    states are left out of the statistics and counted (``excluded``)."""
    step, lin = columns.get("mu_step"), columns.get("mu_linear")
    if step is None or lin is None:
        return np.zeros(columns["pressure"].shape, dtype=bool)
    ok = np.isfinite(step) & np.isfinite(lin)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok &= np.abs(step - lin) <= agree * np.maximum(np.abs(lin), 1e-12)
    return ok


def bin_by_pressure(runs: Sequence[dict], edges: np.ndarray, key: str = "mu_step",
                    agree: float = 0.05) -> list[dict]:
    """Per NΩ and Π bin: mean, standard error (σ/√n) and count of ``key`` over the tangent
    states (:func:`tangent_states`), and how many measured states were excluded."""
    out = []
    by_material: dict[float, list[dict]] = {}
    for run in runs:
        by_material.setdefault(float(run["config"]["n_omega"]), []).append(run)
    for n_omega, group in sorted(by_material.items(), reverse=True):
        P = np.concatenate([g["columns"]["pressure"] for g in group])
        values = np.concatenate([
            g["columns"].get(key, np.full(g["columns"]["pressure"].shape, np.nan))
            for g in group])
        tangent = np.concatenate([tangent_states(g["columns"], agree) for g in group])
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            in_bin = (P >= lo) & (P < hi) & np.isfinite(values)
            sel = in_bin & tangent
            v = values[sel]
            out.append({
                "n_omega": n_omega, "pressure_lo": lo, "pressure_hi": hi,
                "pressure_mean": float(P[sel].mean()) if v.size else np.nan,
                "mean": float(v.mean()) if v.size else np.nan,
                "stderr": float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else np.nan,
                "count": int(v.size),
                "excluded": int(np.count_nonzero(in_bin & ~tangent)),
                "runs": len(group),
            })
    return out


def write_binned(path: Path, binned: list[dict]) -> Path:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(binned[0]), lineterminator="\n")
        writer.writeheader()
        for row in binned:
            writer.writerow({k: (repr(float(v)) if isinstance(v, float) else v)
                             for k, v in row.items()})
    return path
