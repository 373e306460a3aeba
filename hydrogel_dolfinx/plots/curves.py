"""Figures of the monolith reference and of measured Π(φ) curves (matplotlib, no DOLFINx).

All stresses are Cauchy stresses in units of NkT (see :mod:`hydrogel_dolfinx.monolith`):

    Π(J) = −s(J),   K(J) = J ds/dJ,   φ = J0/J.

Figures are drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas, so
importing this module neither selects nor disturbs the pyplot backend of an interactive session.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.optimize import brentq

from hydrogel_dolfinx.monolith import compression_modulus, free_swelling_ratio, osmotic_pressure

__all__ = [
    "fraction_label", "phi_at_pressure", "monolith_figure", "pressure_phi_figure",
    "shear_modulus_figure",
]

_DPI = 120
_N_CURVE = 400  # points per analytic curve: smooth at this size, still a small PNG


def fraction_label(value: float) -> str:
    """``1/133`` for values within 1e-9 of a unit fraction, otherwise ``%g``."""
    # NΩ is conventionally quoted as 1/N (solvent molecules per cross-link)
    if value > 0:
        inverse = round(1.0 / value)
        if inverse >= 1 and abs(inverse * value - 1.0) < 1e-9:
            return f"1/{inverse}"
    return f"{value:g}"


def phi_at_pressure(pressure: float, n_omega: float, chi: float = 0.0) -> float:
    """φ = J0/J of the 2D monolith at osmotic pressure Π(J) = ``pressure`` > 0.

    Π rises from 0 at J0 to +∞ as J → 1⁺ (the mixing term diverges at the dry volume), so a
    root lies in (1, J0) and brentq finds it.
    """
    if not pressure > 0:
        raise ValueError(f"pressure must be > 0, got {pressure!r}")
    j0 = free_swelling_ratio(n_omega, chi)

    def excess(J: float) -> float:
        return float(osmotic_pressure(J, n_omega, chi)) - pressure

    # Π diverges only like −ln(J − 1)/NΩ, so for a large NΩ a moderate Π may need J − 1
    # below round-off: refuse rather than return a meaningless φ
    j_low = 1.0 + 1e-13 * j0
    if excess(j_low) <= 0:
        raise ValueError(
            f"pressure {pressure:g} is not reached for J > 1 with n_omega={n_omega:g}, "
            f"chi={chi:g} (Π(1 + 1e-13 J0) = {pressure + excess(j_low):.3g})"
        )
    j = brentq(excess, j_low, j0, xtol=1e-14, rtol=4 * np.finfo(float).eps)
    return j0 / j


def _phi_grid(n_omega: float, chi: float, pressure_max: float) -> np.ndarray:
    """φ from 1 (free swelling, Π = 0) to the φ where Π reaches ``pressure_max``."""
    return np.linspace(1.0, phi_at_pressure(pressure_max, n_omega, chi), _N_CURVE)


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=_DPI)
    return path


def monolith_figure(
    path: str | Path,
    n_omegas: Sequence[float] = (1 / 20, 1 / 133, 1 / 754),
    pressure_max: float = 10.0,
    *,
    chi: float = 0.0,
) -> Path:
    """Two panels of the monolith: (a) K vs Π and (b) Π/K vs Π, 0 < Π < ``pressure_max``.

    Each curve sweeps J = J0/φ downward from free swelling on a fine φ grid. Returns ``path``.
    """
    fig = Figure(figsize=(9.0, 3.8), layout="constrained")
    ax_k, ax_ratio = fig.subplots(1, 2)
    for n_omega in n_omegas:
        J = free_swelling_ratio(n_omega, chi) / _phi_grid(n_omega, chi, pressure_max)
        pressure = osmotic_pressure(J, n_omega, chi)
        modulus = compression_modulus(J, n_omega, chi)
        label = f"NΩ = {fraction_label(n_omega)}"
        ax_k.plot(pressure, modulus, label=label)
        # Π/K is 0/K at free swelling; skip that point only to keep the ratio well defined
        ax_ratio.plot(pressure[1:], pressure[1:] / modulus[1:], label=label)
    ax_k.set_xlabel("Cauchy osmotic pressure Π / NkT")
    ax_k.set_ylabel("Cauchy compression modulus K / NkT")
    ax_k.set_title("(a) K = J ds/dJ", loc="left")
    ax_ratio.set_xlabel("Cauchy osmotic pressure Π / NkT")
    ax_ratio.set_ylabel("Π / K (Cauchy)")
    ax_ratio.set_title("(b) Π / K", loc="left")
    for ax in (ax_k, ax_ratio):
        ax.set_xlim(0.0, pressure_max)
        ax.grid(alpha=0.3)
        ax.legend(frameon=False)
    suffix = f", χ = {chi:g}" if chi else ""
    fig.suptitle(f"Flory–Rehner monolith, d = 2{suffix}")
    return _save(fig, path)


def pressure_phi_figure(
    path: str | Path,
    runs: Iterable[Mapping],
    n_omegas: Iterable[float] | None = None,
) -> Path:
    """Measured Π/NkT vs φ as markers, with the monolith Π(J0/φ) as lines of the same colour.

    ``runs``: dicts with keys ``n_omega``, ``phi``, ``pressure``, ``label`` (and optionally
    ``chi``, default 0). A monolith curve is drawn for every distinct NΩ of ``n_omegas`` and of
    the runs; it spans φ from 1 up to where Π reaches 1.2 × the largest measured Π.
    Returns ``path``.
    """
    runs = list(runs)
    materials: list[tuple[float, float]] = []  # distinct (NΩ, χ) in order of appearance

    def colour_of(n_omega: float, chi: float) -> str:
        for k, (n, c) in enumerate(materials):
            if np.isclose(n, n_omega, rtol=1e-9, atol=0.0) and np.isclose(c, chi):
                return f"C{k % 10}"
        materials.append((float(n_omega), float(chi)))
        return f"C{(len(materials) - 1) % 10}"

    for n_omega in n_omegas or ():
        colour_of(n_omega, 0.0)
    fig = Figure(figsize=(5.6, 4.2), layout="constrained")
    ax = fig.subplots()
    markers = "osD^v<>ph*"
    data_max = 0.0
    for k, run in enumerate(runs):
        phi = np.asarray(run["phi"], dtype=float)
        pressure = np.asarray(run["pressure"], dtype=float)
        colour = colour_of(float(run["n_omega"]), float(run.get("chi", 0.0)))
        ax.plot(phi, pressure, linestyle="none", marker=markers[k % len(markers)],
                color=colour, markerfacecolor="none", label=run["label"])
        if pressure.size:
            data_max = max(data_max, float(np.nanmax(pressure)))
    # unjammed data (all Π ≤ 0) still get a visible stretch of the reference curve
    pressure_max = 1.2 * data_max if data_max > 0 else 1.0
    for k, (n_omega, chi) in enumerate(materials):
        phi = _phi_grid(n_omega, chi, pressure_max)
        pressure = osmotic_pressure(free_swelling_ratio(n_omega, chi) / phi, n_omega, chi)
        ax.plot(phi, pressure, color=f"C{k % 10}", linewidth=1.2,
                label=f"monolith NΩ = {fraction_label(n_omega)}")
    ax.set_xlabel("volume fraction φ = J0 A_dry / A_gel")
    ax.set_ylabel("Cauchy osmotic pressure Π / NkT")
    ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]))
    ax.grid(alpha=0.3)
    ax.legend(frameon=False, fontsize="small")
    return _save(fig, path)


def shear_modulus_figure(path: str | Path, binned: Sequence[Mapping],
                         runs: Sequence[Mapping] = ()) -> Path:
    """μ/NkT vs Π/NkT per NΩ (bin means ± standard error) with the monolith μ = 1; inset
    Π/NkT vs φ of every run (points) with the monolith curves.

    ``binned``: rows of :func:`hydrogel_dolfinx.ensemble.bin_by_pressure`; ``runs``: dicts
    with ``n_omega``, ``phi``, ``pressure``.
    """
    fig = Figure(figsize=(5.6, 4.4), layout="constrained")
    ax = fig.subplots()
    materials = sorted({float(b["n_omega"]) for b in binned}, reverse=True)
    for k, n_omega in enumerate(materials):
        rows = [b for b in binned if float(b["n_omega"]) == n_omega and b["count"] > 0]
        P = np.array([b["pressure_mean"] for b in rows], dtype=float)
        mu = np.array([b["mean"] for b in rows], dtype=float)
        err = np.array([b["stderr"] for b in rows], dtype=float)
        ax.errorbar(P, mu, yerr=np.nan_to_num(err), fmt="o-", ms=4, capsize=2,
                    color=f"C{k}", label=f"NΩ = {fraction_label(n_omega)}")
    ax.axhline(1.0, color="red", linewidth=1.2, label="monolith (2D): μ = NkT")
    ax.set_xlabel("Cauchy osmotic pressure Π / NkT")
    ax.set_ylabel("shear modulus μ / NkT")
    ax.set_xlim(left=0.0)
    ax.set_ylim(0.0, 1.5)  # head room for the legend above the data
    ax.grid(alpha=0.3)
    ax.legend(frameon=False, fontsize="small", loc="upper left", ncol=2)
    if runs:
        inset = ax.inset_axes([0.6, 0.1, 0.36, 0.3])
        p_max = 0.0
        for run in runs:
            k = materials.index(float(run["n_omega"])) if float(run["n_omega"]) in materials \
                else 0
            inset.plot(run["phi"], run["pressure"], ".", ms=2, color=f"C{k}")
            p_max = max(p_max, float(np.nanmax(run["pressure"])))
        for k, n_omega in enumerate(materials):
            phi = _phi_grid(n_omega, 0.0, max(p_max, 1.0))
            inset.plot(phi, osmotic_pressure(free_swelling_ratio(n_omega) / phi, n_omega),
                       color=f"C{k}", linewidth=1.0)
        inset.set_xlabel("φ", fontsize="x-small")
        inset.set_ylabel("Π / NkT", fontsize="x-small")
        inset.tick_params(labelsize="x-small")
    return _save(fig, path)
