"""Energy minimisation: the SNES minimiser (``minimiser``), the energy items it sums
(``items``), the J > 1 domain of the gel as an item (``domain``) and every LDLᵀ factorisation,
inertia and eigenmode (``linalg``)."""
