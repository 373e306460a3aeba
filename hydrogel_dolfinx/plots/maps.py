"""Figures of one analysed state (:class:`~hydrogel_dolfinx.analysis.state.StateAnalysis`).

Real-space maps are drawn in the display frame of the analysis (each particle translated so
that its centroid lies in the cell) over the cell plus a margin; particles, facets and
triangles that reach into the margin are repeated at their periodic images, so the view is
covered without gaps, and the cell is outlined. Colours:

* pressure Π/NkT (positive = compressive osmotic pressure), sequential map;
* local shear strain γ = (∂x δu_x − ∂y δu_y)/(2ε), diverging map *centred at 1*, the affine
  value (white: the material shears exactly as imposed, blue: less, red: more);
* facet stretch ε_L/ε and slip ω/ε, red > 0 > blue; ω > 0 is a counter-clockwise relative
  rotation of the two particles across the facet;
* Delaunay centroid strain / ε, diverging map centred at 1.

Like :mod:`~hydrogel_dolfinx.plots`, figures are bare Agg :class:`~matplotlib.figure.Figure`
objects (no pyplot state); PNGs are written at 120 dpi.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import Normalize, TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from hydrogel_dolfinx.analysis.facets import fit_amplitude
from hydrogel_dolfinx.plots.curves import _save, fraction_label

if TYPE_CHECKING:  # the figures need no DOLFINx, only the analysis' arrays
    from hydrogel_dolfinx.analysis.state import StateAnalysis

__all__ = ["facet_angle_figure", "pressure_map", "pressure_maps", "shear_map", "slip_map",
           "vertical_facet"]

_MARGIN = 0.06  # view margin around the cell, fraction of the cell size
_SHIFTS = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], dtype=float)
_RED, _BLUE = "#c0392b", "#2c5aa0"


# -- periodic images in a view -----------------------------------------------------------------
def _cell_view(a: StateAnalysis, margin: float = _MARGIN) -> tuple[float, float, float, float]:
    mx, my = margin * a.box
    return -mx, a.box[0] + mx, -my, a.box[1] + my


def _overlaps(lo: np.ndarray, hi: np.ndarray, view) -> np.ndarray:
    """Boxes [lo, hi] (…, 2) meeting the view (x0, x1, y0, y1)."""
    return ((hi[..., 0] >= view[0]) & (lo[..., 0] <= view[1])
            & (hi[..., 1] >= view[2]) & (lo[..., 1] <= view[3]))


def _particle_images(a: StateAnalysis, view) -> np.ndarray:
    """(9, N) bool: particle k drawn shifted by _SHIFTS[i] * box."""
    lo = np.array([(a.x[r] + a.display_shift[k]).min(axis=0) for k, r in enumerate(a.rings)])
    hi = np.array([(a.x[r] + a.display_shift[k]).max(axis=0) for k, r in enumerate(a.rings)])
    s = _SHIFTS[:, None, :] * a.box
    return _overlaps(lo[None] + s, hi[None] + s, view)


def _tile(points: np.ndarray, owner: np.ndarray, images: np.ndarray, box) -> tuple:
    """Copies of per-particle items (``points`` (M, …, 2), ``owner`` (M,)) at every image;
    returns (points, index of the original item)."""
    out, idx = [], []
    for i, s in enumerate(_SHIFTS):
        sel = np.flatnonzero(images[i][owner])
        out.append(points[sel] + s * box)
        idx.append(sel)
    return np.concatenate(out), np.concatenate(idx)


def _point_images(p: np.ndarray, box, view) -> tuple[np.ndarray, np.ndarray]:
    """Copies of points p (M, 2) inside the view, with the original index."""
    q = p[None, :, :] + _SHIFTS[:, None, :] * box
    inside = _overlaps(q, q, view)
    return q[inside], np.nonzero(inside)[1]


def _frame(ax, a: StateAnalysis, view) -> None:
    ax.add_patch(Rectangle((0.0, 0.0), a.box[0], a.box[1], fill=False, lw=1.0, color="k"))
    ax.set_xlim(view[0], view[1])
    ax.set_ylim(view[2], view[3])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _cells(ax, a: StateAnalysis, values, images, cmap, norm):
    tri, idx = _tile(a.cell_x, a.cell_particle, images, a.box)
    coll = PolyCollection(tri, array=np.asarray(values)[idx], cmap=cmap, norm=norm,
                          edgecolors="face", linewidths=0.05, rasterized=True)
    ax.add_collection(coll)
    return coll


def _outlines(ax, a: StateAnalysis, images, **kw) -> None:
    rings = [a.x[np.r_[r, r[:1]]] + a.display_shift[k] for k, r in enumerate(a.rings)]
    lines = [ring + s * a.box for i, s in enumerate(_SHIFTS)
             for k, ring in enumerate(rings) if images[i, k]]
    ax.add_collection(LineCollection(lines, **({"colors": "0.3", "linewidths": 0.5} | kw)))


def _labels(ax, a: StateAnalysis, view, fontsize=7) -> None:
    """Particle indices at every image of the centroids inside the view."""
    pts, k = _point_images(a.centroids + a.display_shift, a.box, view)
    for c, i in zip(pts, k, strict=True):
        ax.text(c[0], c[1], str(i), ha="center", va="center", fontsize=fontsize, clip_on=True,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.7})


def _title(a: StateAnalysis) -> str:
    m = a.measurement
    return (f"N = {a.n_particles}, NΩ = {fraction_label(a.n_omega)}, φ = {m['phi']:.3f}, "
            f"Π = {m['pressure']:.3g} NkT")


def _facet_points(a: StateAnalysis) -> tuple[np.ndarray, np.ndarray]:
    """Facet end points (F, 2, 2) and midpoints in the display frame (with particle k)."""
    k = a.kinematics["particles"][:, 0]
    ends = np.array([[f.a, f.b] for f in a.facets]).reshape(-1, 2, 2)
    ends = ends + a.display_shift[k][:, None, :]
    return ends, ends.mean(axis=1)


def _subsample(p: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of at most one point per square bin of side ``spacing`` (the first in
    lexicographic order of the coordinates, so the choice does not depend on the gathered
    order)."""
    order = np.lexsort((p[:, 1], p[:, 0]))
    keys = np.floor(p[order] / spacing).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return order[first]


# -- figures -------------------------------------------------------------------------------------
def pressure_map(a: StateAnalysis, path: str | Path) -> Path:
    """Element pressure Π/NkT on the current configuration, particles labelled by index."""
    return pressure_maps([a], path)


def pressure_maps(analyses: Sequence[StateAnalysis], path: str | Path,
                  labels: Sequence[str] | None = None) -> Path:
    """Element pressure Π/NkT of several states side by side on one colour scale (e.g. one
    packing under two contact models); each title gives the empty share of the cell."""
    cells = np.concatenate([a.cell_pressure for a in analyses])
    norm = Normalize(*np.percentile(cells, [1, 99]))  # element-to-element noise sets the tails
    fig = Figure(figsize=(0.4 + 5.0 * len(analyses), 4.9), layout="constrained")
    axes = fig.subplots(1, len(analyses), squeeze=False)[0]
    for i, (ax, a) in enumerate(zip(axes, analyses, strict=True)):
        view = _cell_view(a)
        images = _particle_images(a, view)
        coll = _cells(ax, a, a.cell_pressure, images, "viridis", norm)
        _outlines(ax, a, images, linewidths=0.3)
        _labels(ax, a, view)
        _frame(ax, a, view)
        title = _title(a)
        if labels is not None:
            skin = a.measurement.get("skin_fraction")
            empty = "" if skin is None else f", empty {100 * skin:.1f} % of the cell"
            title = f"{labels[i]}{empty}\n{title}"
        ax.set_title(title, fontsize="small")
    fig.colorbar(coll, ax=axes.tolist(), shrink=0.85, label="pressure Π / NkT (per element)")
    return _save(fig, path)


def vertical_facet(a: StateAnalysis) -> int | None:
    """Index of the facet with both ends junctions whose θ is closest to 90°."""
    cand = np.flatnonzero(a.both_junctions)
    if cand.size == 0:
        return None
    return int(cand[np.argmin(np.abs(a.theta[cand] - 0.5 * np.pi))])


def _quiver(ax, a: StateAnalysis, view, spacing: float, scale: float) -> None:
    p, idx = _point_images(a.node_x, a.box, view)
    pick = _subsample(p, spacing)
    v = a.node_nonaffine[idx[pick]]
    ax.quiver(p[pick, 0], p[pick, 1], v[:, 0], v[:, 1], angles="xy", scale_units="xy",
              scale=1.0 / scale, width=0.0025, headwidth=3.5, color="k")


def _arrow_scale(a: StateAnalysis, spacing: float, view=None) -> float:
    """1 (to scale) unless the 95th percentile arrow (of the nodes in ``view``, default all)
    would be longer than 1.5 sample spacings; then the factor that makes it that long (near
    jamming δu_na/ε reaches the particle size, and arrows to scale would cover the map)."""
    idx = slice(None) if view is None else _point_images(a.node_x, a.box, view)[1]
    v = np.linalg.norm(a.node_nonaffine[idx], axis=1)
    p95 = float(np.percentile(v, 95)) if v.size else 0.0
    return 1.0 if p95 <= 1.5 * spacing else 1.5 * spacing / p95


def shear_map(a: StateAnalysis, path: str | Path, closeup: int | str | None = None,
              *, arrow_scale: float | None = None) -> Path:
    """Local shear strain γ per element with the non-affine increment per unit strain
    (δu − ε D x)/ε as arrows on a subsample of nodes; arrow length = ``arrow_scale`` × that
    displacement (1: to scale, in length units; None: 1 unless that would swamp the map, see
    the title for the factor used).

    ``closeup``: a facet index, ``"auto"`` (:func:`vertical_facet`) or None (no close-up);
    the close-up shows the facet with all its nodes' arrows and marks its two end junctions
    T (upper) and B (lower) with the third particles met there.
    """
    view = _cell_view(a)
    images = _particle_images(a, view)
    dev = np.percentile(np.abs(a.cell_shear - 1.0), 98)
    norm = TwoSlopeNorm(vcenter=1.0, vmin=1.0 - dev, vmax=1.0 + dev)
    f = vertical_facet(a) if closeup == "auto" else closeup
    fig = Figure(figsize=(10.2 if f is not None else 5.6, 4.9), layout="constrained")
    axes = fig.subplots(1, 2 if f is not None else 1, squeeze=False)[0]
    ax = axes[0]
    coll = _cells(ax, a, a.cell_shear, images, "RdBu_r", norm)
    _outlines(ax, a, images, linewidths=0.3)
    spacing = a.box.max() / 40.0
    scale = _arrow_scale(a, spacing) if arrow_scale is None else float(arrow_scale)
    _quiver(ax, a, view, spacing=spacing, scale=scale)
    _labels(ax, a, view, fontsize=6)
    _frame(ax, a, view)
    ax.set_title(_title(a) + f"\narrows: non-affine δu/ε × {scale:.2g}", fontsize="small")
    if f is not None:
        f = int(f)
        ends, mids = _facet_points(a)
        fac = a.facets[f]
        # the facet plus about a particle radius around it: the junctions' neighbourhoods
        half = 0.5 * fac.length + 0.35 * np.sqrt(a.box.prod() / a.n_particles)
        c = mids[f]
        zoom = (c[0] - half, c[0] + half, c[1] - half, c[1] + half)
        bx = axes[1]
        zimg = _particle_images(a, zoom)
        _cells(bx, a, a.cell_shear, zimg, "RdBu_r", norm)
        _outlines(bx, a, zimg, linewidths=0.6)
        zspacing = 2 * half / 28.0
        zscale = _arrow_scale(a, zspacing, zoom) if arrow_scale is None else scale
        _quiver(bx, a, zoom, spacing=zspacing, scale=zscale)
        _labels(bx, a, zoom, fontsize=9)
        top = int(np.argmax(ends[f][:, 1]))
        for e, name in ((top, "T"), (1 - top, "B")):
            p = ends[f][e]
            bx.plot(*p, "o", ms=7, mfc="none", mec="k", mew=1.5)
            others = ",".join(str(o) for o in fac.others[e])
            bx.annotate(f"{name} ({others})", p, xytext=(6, 6 if name == "T" else -12),
                        textcoords="offset points", fontsize=8, weight="bold")
        k, j = fac.particles
        bx.set_xlim(zoom[0], zoom[1])
        bx.set_ylim(zoom[2], zoom[3])
        bx.set_aspect("equal")
        bx.set_xticks([])
        bx.set_yticks([])
        bx.set_title(f"facet ({k}, {j}): θ = {np.degrees(fac.theta):.0f}°, "
                     f"ω/ε = {a.slip[f]:+.2f}, ε_L/ε = {a.stretch[f]:+.2f} (ends), "
                     f"{a.stretch_vertex[f]:+.2f} (vertices)\narrows × {zscale:.2g}",
                     fontsize="small")
        ax.add_patch(Rectangle((zoom[0], zoom[2]), 2 * half, 2 * half, fill=False, lw=1.0,
                               ls="--", color="k"))
    fig.colorbar(coll, ax=axes.tolist(), shrink=0.85,
                 label="local shear strain γ / ε (1 = affine)")
    return _save(fig, path)


def slip_map(a: StateAnalysis, path: str | Path, *, arrow_scale: float | None = None) -> Path:
    """(a) Facet network: facets as bars coloured by ε_L/ε (width ∝ |ε_L/ε|) and slip arrows
    along each facet's tangent at its midpoint, length ``arrow_scale · |ω/ε|``, red for
    ω > 0, blue for ω < 0. (b) Delaunay triangles of the centroids coloured by their strain
    over ε, with the same arrows. ``arrow_scale`` defaults to half the median facet length
    divided by max(1, 90th percentile of |ω/ε|), so that typical arrows stay on their facet.
    """
    view = _cell_view(a)
    images = _particle_images(a, view)
    ends, mids = _facet_points(a)
    if arrow_scale is None and len(a.facets):
        p90 = float(np.percentile(np.abs(a.slip), 90))
        scale = 0.5 * float(np.median(a.kinematics["length"])) / max(1.0, p90)
    elif arrow_scale is None:
        scale = 1.0
    else:
        scale = float(arrow_scale)
    t = a.kinematics["t"]
    fig = Figure(figsize=(10.2, 4.9), layout="constrained")
    ax, bx = fig.subplots(1, 2)
    _outlines(ax, a, images, colors="0.65", linewidths=0.4)

    # facet bars at every image whose midpoint is in view
    m_img, fidx = _point_images(mids, a.box, view)
    shift = m_img - mids[fidx]
    bars = ends[fidx] + shift[:, None, :]
    snorm = TwoSlopeNorm(vcenter=0.0, vmin=-1.2, vmax=1.2)
    # ε_L between network vertices (the facet strain of the README's model section)
    lc = LineCollection(bars, array=a.stretch_vertex[fidx], cmap="RdBu_r", norm=snorm,
                        linewidths=1.5 + 4.0 * np.minimum(np.abs(a.stretch_vertex[fidx]), 1.5),
                        capstyle="butt")
    ax.add_collection(lc)

    def arrows(axis):
        v = (scale * a.slip[fidx])[:, None] * t[fidx]
        colours = np.where(a.slip[fidx] > 0, _RED, _BLUE)
        axis.quiver(m_img[:, 0], m_img[:, 1], v[:, 0], v[:, 1], color=colours,
                    angles="xy", scale_units="xy", scale=1.0, pivot="middle", width=0.004,
                    headwidth=3.0, zorder=3)

    arrows(ax)
    _labels(ax, a, view, fontsize=6)
    _frame(ax, a, view)
    fig.colorbar(lc, ax=ax, shrink=0.8, label="facet stretch ε_L / ε")
    ax.set_title(f"slip ω/ε: arrows of length {scale:.2g}·|ω/ε| (red > 0, blue < 0); "
                 "bars: stretch", fontsize="small")

    # centroid strain on the periodic Delaunay triangulation
    verts = (a.centroids - np.floor(a.centroids / a.box) * a.box)[a.triangles] \
        + a.images * a.box
    tiles, tidx = [], []
    for s in _SHIFTS:
        v = verts + s * a.box
        keep = np.flatnonzero(_overlaps(v.min(axis=1), v.max(axis=1), view))
        tiles.append(v[keep])
        tidx.append(keep)
    tiles, tidx = np.concatenate(tiles), np.concatenate(tidx)
    strain = a.delaunay["strain"]
    dev = max(float(np.abs(strain - 1.0).max()), 1e-3)
    dnorm = TwoSlopeNorm(vcenter=1.0, vmin=1.0 - dev, vmax=1.0 + dev)
    pc = PolyCollection(tiles, array=strain[tidx], cmap="RdBu_r", norm=dnorm,
                        edgecolors="0.3", linewidths=0.5)
    bx.add_collection(pc)
    arrows(bx)
    c_img, _ = _point_images(a.centroids + a.display_shift, a.box, view)
    bx.plot(c_img[:, 0], c_img[:, 1], ".", color="k", ms=3)
    _frame(bx, a, view)
    fig.colorbar(pc, ax=bx, shrink=0.8, label="Delaunay centroid strain / ε")
    d = a.delaunay
    bx.set_title(f"centroid strain: mean {d['mean']:.3f}, std {d['std']:.3f}",
                 fontsize="small")
    fig.suptitle(_title(a), fontsize="small")
    return _save(fig, path)


def facet_angle_figure(groups: Sequence[Mapping], path: str | Path) -> Path:
    """ω/ε vs θ with sin 2θ (top row) and ε_L/ε vs θ with cos 2θ (bottom row), one column per
    φ (rounded to 0.01), one marker per NΩ; each panel lists the fitted amplitudes A (of
    sin 2θ) and B (of cos 2θ) per NΩ, one legend below.

    ``groups``: dicts with ``n_omega``, ``phi``, ``theta`` (rad), ``omega`` (ω/ε) and
    ``eps_L`` (ε_L/ε), one per analysed state (several states may share NΩ and φ).
    """
    phis = sorted({round(float(g["phi"]), 2) for g in groups})
    materials = sorted({float(g["n_omega"]) for g in groups}, reverse=True)
    markers = "os^Dv<>"
    fig = Figure(figsize=(3.0 * max(len(phis), 1) + 0.6, 5.8), layout="constrained")
    axes = fig.subplots(2, max(len(phis), 1), squeeze=False, sharex=True, sharey="row")
    curve = np.linspace(0.0, np.pi, 181)
    box = {"boxstyle": "round,pad=0.25", "fc": "white", "ec": "0.8", "alpha": 0.8}
    for col, phi in enumerate(phis):
        top, bottom = axes[0, col], axes[1, col]
        top.plot(np.degrees(curve), np.sin(2 * curve), "k-", lw=1.0, label="sin 2θ, cos 2θ")
        bottom.plot(np.degrees(curve), np.cos(2 * curve), "k-", lw=1.0)
        fits_a, fits_b = [], []
        for m, n_omega in enumerate(materials):
            sel = [g for g in groups
                   if round(float(g["phi"]), 2) == phi and float(g["n_omega"]) == n_omega]
            if not sel:
                continue
            th = np.concatenate([np.asarray(g["theta"], float) for g in sel])
            om = np.concatenate([np.asarray(g["omega"], float) for g in sel])
            el = np.concatenate([np.asarray(g["eps_L"], float) for g in sel])
            A, dA, _ = fit_amplitude(th, om, "sin")
            B, dB, _ = fit_amplitude(th, el, "cos")
            style = {"ls": "none", "marker": markers[m % len(markers)], "ms": 4,
                     "mfc": "none", "color": f"C{m}"}
            label = f"NΩ = {fraction_label(n_omega)}"
            top.plot(np.degrees(th), om, label=label, **style)
            bottom.plot(np.degrees(th), el, **style)
            fits_a.append(f"{fraction_label(n_omega)}: A = {A:.2f} ± {dA:.2f}")
            fits_b.append(f"{fraction_label(n_omega)}: B = {B:.2f} ± {dB:.2f}")
        for axis, lines in ((top, fits_a), (bottom, fits_b)):
            axis.text(0.02, 0.03, "\n".join(lines), transform=axis.transAxes, fontsize=6.5,
                      va="bottom", ha="left", bbox=box)
            axis.set_xlim(0, 180)
            axis.set_xticks([0, 45, 90, 135, 180])
            axis.axhline(0.0, color="0.7", lw=0.6)
            axis.grid(alpha=0.3)
        top.set_title(f"φ ≈ {phi:.2f}", fontsize="small")
        bottom.set_xlabel("facet angle θ (deg)")
    axes[0, 0].set_ylabel("facet slip ω / ε")
    axes[1, 0].set_ylabel("facet stretch ε_L / ε")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    for axis in axes[0, 1:]:  # materials missing from the first column
        for h, lab in zip(*axis.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), frameon=False,
               fontsize="small")
    return _save(fig, path)
