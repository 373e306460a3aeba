"""Ensembles of compression runs over seeds and NΩ, on MPI itself.

``mpiexec -n P hydrogel-dolfinx ensemble --ranks-per-run k`` splits ``COMM_WORLD`` into P/k
groups of k ranks (:func:`run_members`). Each group takes the next member not yet taken by
any group — its root creates a claim file atomically (``os.open`` with ``O_EXCL``, which also
works on a cluster's shared file system), so long and short runs share the groups evenly — and
runs it as an ordinary compression on the group's communicator, in the member's own resumable
run directory. A member that fails is recorded in its ``run.json`` and the group moves on.
After each member its model is closed and collected: a long-lived process that built meshes
without freeing them would run out of MPI communicators (every mesh duplicates one).

``part = (i, m)`` restricts a call to the members ``j`` with ``j mod m = i``: the unit of work
of one job of a cluster's job array (README). The statistics over the runs are in
:mod:`hydrogel_dolfinx.analysis.statistics`; :func:`launch` runs one compression as a separate
process (what the benchmarks use for their source runs).
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import uuid
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from mpi4py import MPI

__all__ = ["Member", "launch", "launch_all", "members", "run_dir", "run_members"]


def run_dir(out: Path, n: int, n_omega: str, seed: int) -> Path:
    return Path(out) / f"n{n}_nomega{n_omega.replace('/', '_')}_seed{seed}"


@dataclass(frozen=True)
class Member:
    """One run of an ensemble: its parameters and its directory."""

    config: object  # PackingConfig
    path: Path


def members(given: Mapping[str, object], n_omegas: Sequence[tuple[str, float]],
            seeds: Sequence[int], out: Path) -> list[Member]:
    """Seed-major (an interrupted ensemble still covers every NΩ): a PackingConfig of the
    ``given`` parameters with each ``(text, NΩ)`` and seed; directories named after n, NΩ as
    typed and the seed.

    Each member is made from ``given`` itself, not from another member's config: what the
    user left unset (the surface spacing, R/h) is derived for each NΩ anew, since the
    swelling sets it (h = 0.0667 for NΩ = 1/754 where 1/20 has 0.07). Every member is
    validated here, before any run starts (ParameterError names the parameter)."""
    from hydrogel_dolfinx.config import PackingConfig

    fixed = {k: v for k, v in given.items() if k not in ("n_omega", "seed")}
    todo = []
    for seed in seeds:
        for text, value in n_omegas:
            config = PackingConfig(**fixed, n_omega=value, seed=seed)
            todo.append(Member(config, run_dir(out, config.n, text, seed)))
    return todo


def _claim(path: Path, invocation: str) -> bool:
    """Take ``path`` for this invocation (atomic on POSIX and NFS ≥ 3)."""
    claims = path.parent / ".claims"
    claims.mkdir(parents=True, exist_ok=True)
    try:
        os.close(os.open(claims / f"{path.name}.{invocation}", os.O_CREAT | os.O_EXCL))
        return True
    except FileExistsError:
        return False


def _status(path: Path) -> str | None:
    try:
        return json.loads((path / "run.json").read_text()).get("status")
    except (OSError, ValueError):
        return None


def _finished(status: str | None) -> bool:
    """A run that ended by itself: completed, or failed/stopped with its reason recorded."""
    return status is not None and (status == "completed" or status.startswith(("failed",
                                                                             "stopped")))


def _run_one(member: Member, control, group: MPI.Comm) -> str:
    """Compress (or resume, or extend) one member on ``group``; its status."""
    from hydrogel_dolfinx.protocols.compression import compress

    resume = group.bcast((member.path / "run.json").exists(), root=0)
    log = None
    if group.rank == 0:
        member.path.parent.mkdir(parents=True, exist_ok=True)
        log_file = open(member.path.parent / f"{member.path.name}.log", "a")  # noqa: SIM115
        log = lambda line: print(line, file=log_file, flush=True)  # noqa: E731
    try:
        compress(member.config, control, member.path, resume=resume, comm=group,
                 progress=False, log=log, snapshots=(1.5, 1.73, 1.9, 2.1))
    except (RuntimeError, ValueError) as err:  # recorded in run.json; the group goes on
        if log is not None:
            log(f"ended: {err}")
    finally:
        if group.rank == 0:
            log_file.close()
        gc.collect()  # the member's mesh, matrices and communicator duplicates
    return group.bcast(_status(member.path) if group.rank == 0 else None, root=0)


def run_members(todo: Sequence[Member], control, comm: MPI.Comm = MPI.COMM_WORLD,
                ranks_per_run: int = 1, part: tuple[int, int] = (0, 1), say=None
                ) -> dict[Path, str]:
    """Run the members of ``part`` on groups of ``ranks_per_run`` ranks (module docstring);
    returns ``{path: status}`` of the members this call ran, on every rank."""
    if ranks_per_run < 1 or comm.size % ranks_per_run:
        raise ValueError(f"ranks_per_run must divide the {comm.size} ranks, got "
                         f"{ranks_per_run}")
    index, count = part
    mine = [m for j, m in enumerate(todo) if j % count == index]
    group = comm.Split(color=comm.rank // ranks_per_run, key=comm.rank)
    invocation = comm.bcast(uuid.uuid4().hex, root=0)
    done: dict[Path, str] = {}
    try:
        for member in mine:
            taken = group.bcast(_claim(member.path, invocation) if group.rank == 0 else None,
                                root=0)
            if not taken:
                continue
            status = _run_one(member, control, group)
            done[member.path] = status
            if say is not None and group.rank == 0:
                say(f"{member.path.name}: {status}")
    finally:
        group.Free()
    comm.barrier()
    merged: dict[Path, str] = {}
    for part_done in comm.allgather(done):
        merged.update(part_done)
    return merged


def launch(out: Path, n: int, n_omega: str, seed: int, target_pressure: float,
           extra: Sequence[str] = (), name: str | None = None) -> Path:
    """Run (or resume an interrupted, or skip a finished) compression as a separate process;
    returns its directory (``out/name``, by default named after n, NΩ and seed). A run that
    stopped by itself (``failed: ...``, ``stopped: ...``) is a result and is not redone.
    ``extra``: more command-line options."""
    path = run_dir(out, n, n_omega, seed) if name is None else Path(out) / name
    if not _finished(_status(path)):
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
    """:func:`launch` for each ``(n, NΩ text, seed)``, ``workers`` processes at a time."""
    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(lambda j: launch(out, *j, target_pressure, extra), jobs))
