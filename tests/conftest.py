"""Loaded before the test modules: the DOLFINx wheel (if installed) must set up PETSc/MPI
before any test imports dolfinx or petsc4py."""

import hydrogel_dolfinx  # noqa: F401
