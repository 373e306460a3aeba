"""Every number that defines a packing simulation, validated before any mesh is built.

Contact parameters are tied to the dry surface spacing ``h`` so one number sets the resolution:
``R = contact_range · h``, ``rc = cutoff · R``, ``V0 = contact_strength · NkT · s²`` (an energy
per unit thickness: NkT is an energy per dry area) with ``s = h / degree`` the spacing of the
surface *nodes* (P2 has a mid-edge node). With ``V0 ∝ s²`` the force per unit length of a
facet at a given gap does not depend on ``h`` or on the degree: the pair density per area of
facet is ∝ 1/s².

Node-pair repulsion is a continuous wall only if ``R`` spans several *swollen* node spacings
``√J0 · h``. At ``R ≈ 1.3 √J0 h`` (the MODEL's ``R = 6 h`` for NΩ = 1/754, J0 = 20.3) a
compressed surface opens between two of its nodes and a corner of the neighbour pokes through
(the energy barrier is one stretched edge, far below ``Π`` × its area), so ``R ≥ 2 √J0 h`` is
required. The contact law is part of the model, not of the mesh: ``R = 0.6`` for every NΩ
and every resolution, and a resolution only sets the node spacing, ``h = min(h₀, R / (2 √J0))``
(finer where the swelling demands it, e.g. ``h = 0.0667`` for NΩ = 1/754 at every preset
coarser than that). At fixed R the discretisation error of μ has a limit to converge to; with
``R = 6h`` every mesh had its own skin and μ moved with it
(``benchmarks/fixed_range.py``, ``benchmarks/resolution_ensemble.py``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from hydrogel_dolfinx.contact.node_pair import ContactLaw
from hydrogel_dolfinx.monolith import free_swelling_ratio, validate_material
from hydrogel_dolfinx.parameters import ParameterError, check_positive, from_dict, parameter

__all__ = ["CONTACT_MODELS", "RESOLUTIONS", "RESOLUTION_BIAS", "PackingConfig",
           "default_resolution"]

CONTACT_MODELS = ("node-pair", "barrier", "smooth-barrier")
BARRIER_MODELS = ("barrier", "smooth-barrier")  # the point–edge barriers (contact.barrier*)
POLISH_MODES = ("plain", "definite")  # solver.minimiser: the phase after the energy goes blind
CORRECTION_MODES = ("fresh", "carried")  # solver.minimiser: the inertia correction's start
ROUNDOFF_MODES = ("resolved", "plain")  # solver.minimiser: the energy and ‖∇E‖ at round-off
CUT_SEARCH_MODES = ("backtrack", "minimum")  # solver.minimiser: a step an item cut
DEFAULT_RANGE = 0.6  # R (dry units): the skin of the contact law, for every resolution
MIN_RANGE_RATIO = 6.0  # R / h: the MODEL's "R ≈ 6 spacings", kept where h is coarse
MIN_SWOLLEN_SPACINGS = 2.0  # R / (√J0 h)
# parameters whose default changed, at the value the runs written before they existed were
# computed with (a run resumed without them must continue as it began)
PREDATED = {"newton_iterations": 40, "roundoff": "plain", "polish": "plain"}

# named resolutions: the nominal dry surface spacing h₀ (R = 0.6 for all). μ at 18 fixed
# states of 16 particles (NΩ = 1/133, Π ≈ 2 and 6) against h = 0.025, mean bias and its
# bound (|mean| + 2 s.e.): coarse +7.8 % (9.8 %), default +1.3 % (2.0 %), fine +0.5 %
# (0.8 %), accurate +0.1 % (0.4 %) (benchmarks/fixed_range.py, README "Resolution"). The
# default is the cheapest within 2 %, accurate the cheapest within 0.5 %; φ at equal Π is
# the same on all of them to 0.003 %.
RESOLUTIONS = {"coarse": 0.1, "default": 0.07, "fine": 0.05, "accurate": 0.035}
RESOLUTION_BIAS = {"coarse": "+8 %", "default": "+1.3 %", "fine": "+0.5 %", "accurate": "+0.1 %"}
DEFAULT_SPACING = RESOLUTIONS["default"]


def default_resolution(n_omega, chi=0.0, surface_spacing=None, contact_range=None,
                       resolution: str = "default"):
    """(h, R/h) with the unset ones filled in. With neither given, ``R = 0.6`` and
    ``h = min(h₀, R / (2√J0))`` for the nominal spacing ``h₀`` of ``resolution``; with h
    given, ``R = 0.6`` where that spans at least 6 dry and 2 swollen spacings, else the
    smallest R that does; with R/h given, ``h = h₀``."""
    if resolution not in RESOLUTIONS:
        raise ValueError(f"resolution must be one of {sorted(RESOLUTIONS)}, got {resolution!r}")
    if surface_spacing is not None and contact_range is not None:
        return surface_spacing, contact_range
    validate_material(n_omega, chi, 2)
    stretch = float(np.sqrt(free_swelling_ratio(n_omega, chi)))
    need = MIN_SWOLLEN_SPACINGS * stretch  # smallest R/h
    h0 = RESOLUTIONS[resolution]
    if surface_spacing is None and contact_range is None:
        ratio = _range_ratio(h0)
        if ratio >= need:
            return h0, ratio
        return ratio * h0 / need, need
    if contact_range is None:
        return surface_spacing, max(_range_ratio(surface_spacing), MIN_RANGE_RATIO, need)
    return h0, contact_range


def _material_error(err: ValueError) -> ParameterError:
    return ParameterError("chi" if str(err).startswith("chi") else "n_omega", str(err))


def _range_ratio(h: float) -> float:
    # R/h with R = 0.6, rounded so that whole ratios stay whole (0.6/0.1 is 5.999999999999999
    # in floating point): the stored parameters of a run must compare equal when it resumes
    return round(DEFAULT_RANGE / h, 12)


@dataclass(frozen=True)
class PackingConfig:
    """Every number that defines a packing simulation (units: NkT = 1, small dry radius 1)."""

    n: int = parameter(4, "particles per side, N = n² (≥ 2)")
    seed: int = parameter(1, "seed of the species assignment and the site jitter")
    n_omega: float = parameter(1 / 133, "cross-links per solvent volume NΩ", shown="1/133")
    chi: float = parameter(0.0, "Flory χ")
    ratio: float = parameter(1.4, "dry radius ratio large/small")
    resolution: str = parameter(
        "default", "surface spacing h by name (with R = 0.6), where surface_spacing and "
        "contact_range are not given: " + ", ".join(
            f"{k} {v:g} (μ {RESOLUTION_BIAS[k]})" for k, v in RESOLUTIONS.items())
        + "; finer where the swelling needs it, min(h, R/(2√J0))", kind="str",
        states=False, choices=tuple(RESOLUTIONS))
    surface_spacing: float | None = parameter(
        None, "dry surface node spacing h (default: from resolution)", "dry length")
    interior_spacing: float | None = parameter(
        None, "interior element size (default min(0.5, 6h))", "dry length")
    degree: int = parameter(1, "Lagrange degree of u, 1 or 2 (P2 packings stall with the "
                            "node-pair contact: a surface element folds)")
    contact: str = parameter(
        "node-pair", "contact model: node-pair (the paper's power law between surface nodes of "
        "different particles), barrier (sharp point–edge barrier, self-contact included, "
        "summed over every nearby edge) or smooth-barrier (the same barrier with the edges of "
        "a surface weighted by a partition of unity: no node counted twice, frictionless)",
        kind="str", choices=CONTACT_MODELS)
    barrier_width: float = parameter(0.03, "barrier contact: activation distance d̂",
                                     "dry length")
    barrier_pressure: float = parameter(
        10.0, "barrier contact: the contact pressure at which two flat free-swollen surfaces "
        "rest d̂/2 apart (sets the stiffness)", "NkT")
    contact_range: float | None = parameter(None, "contact length R / h (default: R = 0.6)")
    contact_strength: float = parameter(1.0, "contact strength V0 / (NkT s²), s the dry "
                                        "surface node spacing")
    contact_exponent: float = parameter(12.0, "contact exponent a")
    cutoff: float = parameter(1.5, "contact cut-off rc / R")
    clearance: float = parameter(3.0, "initial gap between swollen grid neighbours", "rc")
    jitter: float = parameter(0.25, "random site displacement (breaks the grid symmetry)",
                              "rc")
    atol: float = parameter(1e-9, "‖∇E‖₂ accepted as equilibrium", "NkT·dry length")
    newton_iterations: int = parameter(
        100, "Newton iterations per solve phase (a solve that runs out rejects its step, "
        "which is then halved)")
    polish: str | None = parameter(
        None, "Newton once the energy's round-off hides its decrease: plain (no inertia "
        "correction, residual line search; converges to saddles too) or definite (the "
        "inertia-corrected step, critical-point line search from gradients alone)",
        kind="str", choices=POLISH_MODES, shown="definite for the barriers, plain for node "
        "pairs")
    correction: str = parameter(
        "fresh", "inertia correction of an indefinite Newton step: fresh (the Hessian itself "
        "factorised first at every iteration) or carried (the last iteration's shift, shrunk "
        "by √10, tried first: one factorisation per iteration while it suffices)",
        kind="str", choices=CORRECTION_MODES)
    roundoff: str = parameter(
        "resolved", "round-off of the energy and the residual: resolved (the line search on "
        "the energy change from the solve's start, exact to ~1e-12 where the energy itself "
        "is ~1e-9; ‖∇E‖ accepted at its measured round-off floor where atol is below it, up "
        "to 10 × atol) or plain (the total energy, atol alone: runs before this option)",
        kind="str", choices=ROUNDOFF_MODES)
    cut_search: str = parameter(
        "backtrack", "line search of a Newton step that a contact or the J > 1 domain cut: "
        "backtrack (the energy line search from the cut end) or minimum (from the energy's "
        "minimum along the cut step, golden section)", kind="str", choices=CUT_SEARCH_MODES)
    # core–shell particles: these particles get a concentric core of dry radius
    # core_radius × their own, made of NΩ = core_n_omega (same χ); the rest is the shell
    core_particles: tuple[int, ...] = parameter(
        (), "particles (0-based indices, comma list) with a concentric core of another NΩ")
    core_radius: float = parameter(0.5, "core dry radius / particle dry radius")
    core_n_omega: float = parameter(1 / 20, "NΩ of the cores", shown="1/20")

    def __post_init__(self):
        object.__setattr__(self, "core_particles", tuple(int(k) for k in self.core_particles))
        if self.polish is None:  # the barriers stall near jamming with plain (README, "Solver")
            object.__setattr__(self, "polish",
                               "definite" if self.contact in BARRIER_MODELS else "plain")
        if self.resolution not in RESOLUTIONS:
            raise ParameterError("resolution", f"resolution must be one of "
                                 f"{sorted(RESOLUTIONS)}, got {self.resolution!r}")
        try:
            h, c = default_resolution(self.n_omega, self.chi, self.surface_spacing,
                                      self.contact_range, self.resolution)
        except ValueError as err:
            raise _material_error(err) from None
        object.__setattr__(self, "surface_spacing", h)
        object.__setattr__(self, "contact_range", c)
        self.validate()

    @classmethod
    def from_dict(cls, values) -> PackingConfig:
        """The config of a saved run (``run.json``); parameters it predates get the value it
        was computed with (:data:`PREDATED`), or else their default."""
        return from_dict(cls, {**PREDATED, **values}, "packing parameters")

    # -- derived ---------------------------------------------------------------------------
    @property
    def j0(self) -> float:
        return free_swelling_ratio(self.n_omega, self.chi)

    @property
    def core_j0(self) -> float:
        return free_swelling_ratio(self.core_n_omega, self.chi)

    @property
    def barrier_contact(self) -> bool:
        """True for the point–edge barriers (plain pair sum or partition of unity)."""
        return self.contact in BARRIER_MODELS

    @property
    def barrier_law(self):
        """The barrier contact's (d̂, κ): κ from ``barrier_pressure``
        (:func:`~hydrogel_dolfinx.contact.barrier_item.stiffness`)."""
        from hydrogel_dolfinx.contact.barrier import BarrierLaw
        from hydrogel_dolfinx.contact.barrier_item import stiffness

        return BarrierLaw(self.barrier_width,
                          stiffness(self.barrier_width, self.barrier_pressure, self.j0))

    @property
    def contact_law(self) -> ContactLaw:
        h = self.surface_spacing
        R = self.contact_range * h
        node = h / self.degree  # surface node spacing
        return ContactLaw(V0=self.contact_strength * node * node, R=R,
                          a=self.contact_exponent, rc=self.cutoff * R)

    def as_dict(self) -> dict:
        """JSON-ready parameters (:meth:`from_dict` restores them)."""
        d = dataclasses.asdict(self)
        d["core_particles"] = list(self.core_particles)
        return d

    def validate(self) -> None:
        """Clear errors naming the parameter, before any mesh is built."""
        if int(self.n) != self.n or self.n < 2:
            raise ParameterError("n", f"n must be an integer >= 2, got {self.n!r}")
        try:
            validate_material(self.n_omega, self.chi, 2)
        except ValueError as err:
            raise _material_error(err) from None
        if self.degree not in (1, 2):
            raise ParameterError("degree", f"degree must be 1 or 2, got {self.degree!r}")
        check_positive(self, "surface_spacing", "contact_range", "contact_strength",
                       "contact_exponent", "clearance", "atol", "newton_iterations",
                       "ratio")
        if self.interior_spacing is not None:
            check_positive(self, "interior_spacing")
        if not self.cutoff > 1.0:
            raise ParameterError("cutoff", f"cutoff (rc/R) must be > 1, got {self.cutoff!r}")
        if not 0 <= self.jitter <= 0.25 * self.clearance:
            raise ParameterError(
                "jitter", f"jitter must lie in [0, clearance/4] = [0, {0.25 * self.clearance}]"
                f", got {self.jitter!r}")
        self._validate_cores()
        if self.contact not in CONTACT_MODELS:
            raise ParameterError("contact", f"contact must be one of {list(CONTACT_MODELS)}, "
                                 f"got {self.contact!r}")
        if self.polish not in POLISH_MODES:
            raise ParameterError("polish", f"polish must be one of {list(POLISH_MODES)}, "
                                 f"got {self.polish!r}")
        if self.correction not in CORRECTION_MODES:
            raise ParameterError("correction", "correction must be one of "
                                 f"{list(CORRECTION_MODES)}, got {self.correction!r}")
        if self.cut_search not in CUT_SEARCH_MODES:
            raise ParameterError("cut_search", "cut_search must be one of "
                                 f"{list(CUT_SEARCH_MODES)}, got {self.cut_search!r}")
        if self.roundoff not in ROUNDOFF_MODES:
            raise ParameterError("roundoff", "roundoff must be one of "
                                 f"{list(ROUNDOFF_MODES)}, got {self.roundoff!r}")
        if self.barrier_contact:
            self._validate_barrier()
            return
        stretch = np.sqrt(self.j0)
        h, R = self.surface_spacing, self.contact_range * self.surface_spacing
        rc = self.cutoff * R
        # nodes of one surface must not poke between the swollen nodes of another
        if R < MIN_SWOLLEN_SPACINGS * stretch * h * (1.0 - 1e-12):
            raise ParameterError(
                "contact_range",
                f"contact_range R/h = {self.contact_range:g} is too short for n_omega = "
                f"{self.n_omega:g}: R = {R:.3g} must be >= {MIN_SWOLLEN_SPACINGS:g} swollen "
                f"surface spacings sqrt(J0)·h = {stretch * h:.3g} (else surfaces interpenetrate "
                f"between nodes); use contact_range >= {MIN_SWOLLEN_SPACINGS * stretch:.3g}"
            )
        # the skin (≈ R) must stay a small part of the smallest swollen particle
        if rc > 0.5 * stretch:
            raise ParameterError(
                "surface_spacing",
                f"mesh too coarse for the contact range: surface_spacing h = {h:g} gives a "
                f"contact cut-off rc = {rc:.3g} > half the swollen small radius "
                f"({0.5 * stretch:.3g}); use surface_spacing <= "
                f"{0.5 * stretch / (self.cutoff * self.contact_range):.3g}"
            )

    def _validate_barrier(self) -> None:
        check_positive(self, "barrier_width", "barrier_pressure")
        if self.degree != 1:
            raise ParameterError("degree", "the barrier contact acts on P1 surfaces: degree 1")
        # the skin it leaves must stay a small part of the particles, and the self-contact
        # exclusion along a ring is exact only for d̂ below the dry radius
        if not self.barrier_width <= 0.25:
            raise ParameterError(
                "barrier_width", f"barrier_width d̂ = {self.barrier_width:g} is larger than a "
                "quarter of the small particles' dry radius (1): the gaps it leaves would be "
                "a large part of the packing; use barrier_width <= 0.25")

    def _validate_cores(self) -> None:
        cores = self.core_particles
        if not cores:
            return
        n_particles = self.n * self.n
        bad = [k for k in cores if not 0 <= k < n_particles]
        if bad or len(set(cores)) != len(cores):
            raise ParameterError(
                "core_particles",
                f"core_particles must be distinct particle indices in [0, {n_particles - 1}], "
                f"got {list(cores)}")
        if not (np.isfinite(self.core_n_omega) and self.core_n_omega > 0):
            raise ParameterError("core_n_omega", "core_n_omega must be finite and > 0, got "
                                 f"{self.core_n_omega!r}")
        # the core boundary must stay clear of the graded surface layer and the contact skin
        shell = (1.0 - self.core_radius) * 1.0  # dry shell thickness of a small particle
        if not 0.0 < self.core_radius < 1.0 or shell < 3.0 * self.surface_spacing:
            raise ParameterError(
                "core_radius",
                f"core_radius must lie in (0, 1) and leave a dry shell of at least 3 surface "
                f"spacings ({3.0 * self.surface_spacing:.3g}) in a small particle, got "
                f"{self.core_radius!r}")
