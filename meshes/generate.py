"""Regenerate the small reference packing meshes in this directory.

Usage (from the repository root)::

    .venv/bin/python meshes/generate.py

For every entry of ``REFERENCE_MESHES`` this writes ``<name>.msh`` (Gmsh MSH 4.1, ASCII; dry
disks, physical groups ``particle_k`` = (2, k+1) and ``surface_k`` = (1, k+1)) and
``<name>.json`` with the generation parameters and the resulting packing (centres, dry radii,
species, box, stretch), so tests can rebuild and compare without re-deriving the layout.
"""

from __future__ import annotations

# isort: off
import hydrogel_dolfinx  # noqa: F401  (first: loads the DOLFINx wheel, if installed)
# isort: on
import json
from pathlib import Path
from typing import Any

import gmsh
from mpi4py import MPI

from hydrogel_dolfinx.geometry import write_msh
from hydrogel_dolfinx.packing import bidisperse_grid

HERE = Path(__file__).resolve().parent

REFERENCE_MESHES: list[dict[str, Any]] = [
    {
        "name": "packing_n2_seed1",
        "packing": {"n": 2, "seed": 1, "j0": 8.99301},
        "mesh": {"surface_spacing": 0.2, "order": 1},
    },
    {
        "name": "packing_n2_seed1_p2",
        "packing": {"n": 2, "seed": 1, "j0": 8.99301},
        "mesh": {"surface_spacing": 0.2, "order": 2},
    },
    {
        # Odd N = 9: 4 large, 5 small.
        "name": "packing_n3_seed2",
        "packing": {"n": 3, "seed": 2, "j0": 8.99301},
        "mesh": {"surface_spacing": 0.25, "order": 1},
    },
]


def main() -> None:
    comm = MPI.COMM_SELF
    for entry in REFERENCE_MESHES:
        packing = bidisperse_grid(**entry["packing"])
        msh = write_msh(packing, HERE / f"{entry['name']}.msh", comm=comm, **entry["mesh"])
        meta = {
            **entry,
            "gmsh_version": gmsh.__version__,
            "centers": packing.centers.tolist(),
            "radii": packing.radii.tolist(),
            "species": packing.species.tolist(),
            "box": packing.box.tolist(),
            "stretch": packing.stretch,
        }
        (HERE / f"{entry['name']}.json").write_text(json.dumps(meta, indent=1) + "\n")
        print(f"wrote {msh.relative_to(HERE.parent)} ({msh.stat().st_size / 1024:.0f} kB)")


if __name__ == "__main__":
    main()
