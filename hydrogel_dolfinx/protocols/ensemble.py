"""Ensembles of compression runs over seeds and NΩ, and their statistics binned in Π.

Each run is its own ``hydrogel-dolfinx compress`` process (no shared state; an interrupted
ensemble resumes every unfinished run); the statistics over the runs are in
:mod:`hydrogel_dolfinx.analysis.statistics`.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

__all__ = ["launch", "launch_all", "run_dir"]


def run_dir(out: Path, n: int, n_omega: str, seed: int) -> Path:
    return Path(out) / f"n{n}_nomega{n_omega.replace('/', '_')}_seed{seed}"


def launch(out: Path, n: int, n_omega: str, seed: int, target_pressure: float,
           extra: Sequence[str] = (), name: str | None = None) -> Path:
    """Run (or resume, or skip if completed) one compression; returns its directory
    (``out/name``, by default named after n, NΩ and seed). ``extra``: more CLI options."""
    path = run_dir(out, n, n_omega, seed) if name is None else Path(out) / name
    status = None
    if (path / "run.json").exists():
        status = json.loads((path / "run.json").read_text()).get("status")
    if status != "completed":
        cmd = [sys.executable, "-m", "hydrogel_dolfinx.cli", "compress", "--n", str(n),
               "--seed", str(seed), "--n-omega", n_omega,
               "--target-pressure", str(target_pressure), "--out", str(path), "--quiet",
               "--no-progress", *extra]
        if (path / "run.json").exists():
            cmd.append("--resume")
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path.parent / f"{path.name}.log", "a") as log:
            subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=False)
    return path


def launch_all(out: Path, jobs: Iterable[tuple[int, str, int]], target_pressure: float,
               workers: int = 2, extra: Sequence[str] = ()) -> list[Path]:
    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(lambda j: launch(out, *j, target_pressure, extra), jobs))
