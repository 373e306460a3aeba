"""Friction of the discretised contact: two flat surfaces slid past each other at a fixed gap.

Both contact models are frictionless in the continuum, but on polygonal surfaces their energy
depends on where the nodes of one surface sit against those of the other. Here the bottom
surface of a rigid block B (length W) slides by two node spacings over the flat top of a
wider block A, at the gap where the normal pressure is p; the tangential force F_t(s) over the
mean normal force F_n is the friction the discretisation adds. The surfaces are swollen
(current node spacing √J0·h, NΩ = 1/133) and the laws are the package's own, evaluated by its
kernels (``contact.node_pair`` with ``neighbors``, ``contact.barrier.PeriodicBarrier`` with the
stiffness rule of ``contact.barrier_item``):

* node pairs, R = 0.6, V0 = NkT h², for h = 0.1, 0.07, 0.05, 0.035;
* the barrier (plain pair sum, ``--contact barrier``), d̂ = 0.1, 0.03, 0.01, for the same h;
* the smooth barrier (partition of unity over the edges, ``--contact smooth-barrier``), the
  same d̂ and h.

Curved surfaces (the smooth barrier only, which is frictionless on flat ones): B's concave
inner arc turns about the centre of a regular polygon A of radius rho = √J0 (a free-swollen small
particle, the most curved contact a packing has), at the gap where the normal pressure is p.
Between a vertex of B and A the gap then varies by the polygon's sagitta rho (1 − cos(π/n_A))
≈ spacing²/(8 rho) as the vertex passes from a node of A to an edge midpoint: a ripple of the
faceted geometry itself, which matters once the gap (≈ 0.7 d̂) is not large against it. The
same h, d̂ down to 0.003, and friction = max |torque/rho| / mean F_n.

Two registries: B's node spacing equal to A's (commensurate: every node of B meets a node of A
at once, the worst case) and 6.18 % longer (incommensurate: the nodes meet one after another;
what is left is the ends of B and the imperfect cancellation). A facet of a packing lies
between the two. Reported: the gap and max |F_t| / mean F_n over the slide.

    python benchmarks/contact_friction.py [--report-only]

Seconds to run; raw results in ``benchmarks/data/contact_friction.json``.
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np

NAME = "contact_friction"
N_OMEGA = 1 / 133
PRESSURES = (3.0, 10.0)
SPACINGS = (0.1, 0.07, 0.05, 0.035)
DHATS = (0.1, 0.03, 0.01)
CURVED_DHATS = (0.1, 0.03, 0.01, 0.003)
ARC = 2.0  # angle of B's arc on the curved slide (radians: ≈ 6 long, one particle diameter)
LENGTH = 24.0  # of B (current units, ≈ 4 particle diameters: a long facet)
INCOMMENSURATE = 1.0618
SAMPLES = 161  # over a slide of two node spacings


def _side(a, b, n):
    """n points from a to b (b excluded), evenly spaced."""
    t = np.arange(n)[:, None] / n
    return np.asarray(a) + t * (np.asarray(b) - np.asarray(a))


def _rectangle(x0, n, spacing, y0, y1, fine_top):
    """A counter-clockwise ring, n · spacing long: the side facing the other block has
    exactly that node spacing (so equal spacings are exactly commensurate), the others are
    coarse (they never come near the other block)."""
    x1 = x0 + n * spacing
    coarse = lambda a, b: _side(a, b, max(1, round(np.hypot(*np.subtract(b, a)) / 0.5)))  # noqa: E731
    bottom = coarse((x0, y0), (x1, y0)) if fine_top else _side((x0, y0), (x1, y0), n)
    top = _side((x1, y1), (x0, y1), n) if fine_top else coarse((x1, y1), (x0, y1))
    return np.vstack([bottom, coarse((x1, y0), (x1, y1)), top, coarse((x0, y1), (x0, y0))])


def _bisect_gap(forces, target, lo, hi):
    """The gap in [lo, hi] at which the normal force of ``forces(gap, 0)`` is ``target``
    (bisection: the force falls with the gap)."""
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if forces(mid, 0.0)[1] > target else (lo, mid)
    return 0.5 * (lo + hi)


class Pair:
    """Blocks A (below, top side at y = 0) and B (above, bottom side at y = gap)."""

    def __init__(self, spacing_a, spacing_b, law, stretch):
        n_b = round(LENGTH / spacing_b)
        n_a = round((LENGTH + 12.0) / spacing_a)
        # A overhangs B by about 6 on either side; B's nodes start midway between A's
        a = _rectangle(-6.0 - 0.5 * spacing_a, n_a, spacing_a, -4.0, 0.0, fine_top=True)
        b = _rectangle(0.0, n_b, spacing_b, 0.0, 4.0, fine_top=False)
        self.x0 = np.vstack([a, b])
        self.na = len(a)
        self.owner = np.r_[np.zeros(len(a), int), np.ones(len(b), int)]
        self.box = np.array([LENGTH + 40.0, 40.0])
        self.law = law
        self.kernel = None
        if law["kind"] in ("barrier", "smooth-barrier"):
            from hydrogel_dolfinx.contact.barrier import BarrierLaw, PeriodicBarrier
            from hydrogel_dolfinx.contact.smooth_barrier import SmoothPeriodicBarrier

            rings = [np.arange(len(a)), len(a) + np.arange(len(b))]
            kind = PeriodicBarrier if law["kind"] == "barrier" else SmoothPeriodicBarrier
            self.kernel = kind(self.x0 / stretch, rings, self.owner,
                                          BarrierLaw(law["dhat"], law["stiffness"]),
                                          skin=law["dhat"])

    def forces(self, gap, slide):
        """(F_t, F_n) on B: minus the energy gradient summed over B's nodes."""
        x = self.x0.copy()
        x[self.na:] += (slide, gap)
        if self.kernel is not None:
            self.kernel.update(x, self.box, rebuild=True)
            g = self.kernel.gradient()
        else:
            from hydrogel_dolfinx import neighbors
            from hydrogel_dolfinx.contact import node_pair

            law = self.law["law"]
            pairs = neighbors.allocate(x, self.owner, self.box, law.rc, 0.0).pairs
            g = node_pair.gradient(law, x, pairs, self.box)
        f = -g[self.na:].sum(axis=0)
        return float(f[0]), float(f[1])

    def gap_at(self, pressure, lo, hi):
        """The gap at which F_n / LENGTH = pressure."""
        return _bisect_gap(self.forces, pressure * LENGTH, lo, hi)


class CurvedPair:
    """A regular polygon A of radius rho (centred at the origin) and an annular sector B whose
    inner, concave side carries the fine nodes, its edge midpoints on the circle of radius rho
    (B's nodes lie outside it by B's sagitta); ``forces(gap, turn)`` moves B out radially by
    ``gap`` at its edge midpoints and turns it by ``turn`` about the origin. The clearance
    between the polygons is then ``gap`` at every turn: at its smallest where a node of A
    faces the midpoint of an edge of B."""

    def __init__(self, spacing, ratio, law, stretch, rho):
        n_a = round(2 * np.pi * rho / spacing)
        pitch = 2 * np.pi / n_a
        t = np.arange(n_a) * pitch
        a = rho * np.column_stack([np.cos(t), np.sin(t)])  # counter-clockwise
        n_b = round(ARC / (ratio * pitch))
        # B's nodes start midway between A's angles; the ring runs counter-clockwise: the outer
        # arc (coarse) up, the inner arc (fine) back down
        t0 = 0.5 * np.pi - 0.5 * n_b * ratio * pitch + 0.5 * pitch
        t1 = t0 + n_b * ratio * pitch
        n_out = max(2, round((rho + 4.0) * ARC / 0.5))
        to = t0 + (t1 - t0) * np.arange(n_out) / n_out
        ti = t1 - (t1 - t0) * np.arange(n_b + 1) / n_b
        self.lift = 1.0 / np.cos(0.5 * ratio * pitch)  # node radius / edge-midpoint radius
        b = np.vstack([(rho + 4.0) * np.column_stack([np.cos(to), np.sin(to)]),
                       rho * self.lift * np.column_stack([np.cos(ti), np.sin(ti)])])
        self.fine = len(a) + n_out + np.arange(n_b + 1)
        self.x0 = np.vstack([a, b])
        self.na = len(a)
        self.radial = self.x0 / np.linalg.norm(self.x0, axis=1)[:, None]
        self.rho = rho
        self.box = np.full(2, 4 * (rho + 6.0))
        from hydrogel_dolfinx.contact.barrier import BarrierLaw
        from hydrogel_dolfinx.contact.smooth_barrier import SmoothPeriodicBarrier

        owner = np.r_[np.zeros(len(a), int), np.ones(len(b), int)]
        rings = [np.arange(len(a)), len(a) + np.arange(len(b))]
        self.kernel = SmoothPeriodicBarrier(self.x0 / stretch, rings, owner,
                                            BarrierLaw(law["dhat"], law["stiffness"]),
                                            skin=law["dhat"])

    def forces(self, gap, turn):
        """(torque / rho, F_n) on B: F_n the outward radial force, from minus the gradient."""
        x = self.x0.copy()
        x[self.na:] += gap * self.lift * self.radial[self.na:]
        c, s = np.cos(turn), np.sin(turn)
        x[self.na:] = x[self.na:] @ np.array([[c, s], [-s, c]])
        self.kernel.update(x, self.box, rebuild=True)
        f = -self.kernel.gradient()[self.na:]
        xb = x[self.na:]
        torque = np.sum(xb[:, 0] * f[:, 1] - xb[:, 1] * f[:, 0])
        r = xb / np.linalg.norm(xb, axis=1)[:, None]
        return float(torque / self.rho), float(np.sum(f * r))

    def gap_at(self, pressure, lo, hi):
        """The gap at which F_n over the arc length rho · ARC is ``pressure``."""
        return _bisect_gap(self.forces, pressure * self.rho * ARC, lo, hi)


def coverage(polygon, points, delta, reach):
    """Per point: the sum over the polygon's edges within ``reach`` of the smooth barrier's
    edge weights omega_e (``contact.smooth_barrier``; ramp half-width ``delta`` at every node).
    One on a straight surface; below one above a convex node whose turn the ramps do not span,
    nothing where no edge is within reach."""
    from hydrogel_dolfinx.contact.smooth_barrier import ramp

    a, b = polygon, np.roll(polygon, -1, axis=0)
    length = np.linalg.norm(b - a, axis=1)
    t = (b - a) / length[:, None]
    r = points[:, None, :] - a[None]
    s = np.einsum("pek,ek->pe", r, t)
    closest = a[None] + np.clip(s, 0.0, length)[..., None] * t[None]
    near = np.linalg.norm(points[:, None, :] - closest, axis=2) <= reach
    w = ramp(s / delta)[0] * ramp((length - s) / delta)[0]
    return np.where(near, w, 0.0).sum(axis=1)


def _curved_case(law, h, pressure, stretch, ratio):
    rho = stretch  # a free-swollen particle of dry radius 1
    pair = CurvedPair(stretch * h, ratio, law, stretch, rho)
    pitch = 2 * np.pi / pair.na
    gap = pair.gap_at(pressure, 1e-6 * law["dhat"], law["dhat"])
    turns = np.linspace(0.0, 2 * pitch, SAMPLES)
    f = np.array([pair.forces(gap, t) for t in turns])
    sagitta = rho * (1.0 - np.cos(0.5 * pitch))
    # the kernel's ramp half-width (dry edges of A) and search distance
    from hydrogel_dolfinx.contact.smooth_barrier import RAMP

    dry_edge = np.linalg.norm(pair.x0[1] - pair.x0[0]) / stretch
    delta = min(RAMP * law["dhat"], 0.25 * dry_edge)
    on_circle = (rho + gap) * np.column_stack([np.cos(turns), np.sin(turns)])
    weights = coverage(pair.x0[:pair.na], on_circle, delta, np.hypot(law["dhat"], delta))
    return {"coverage_min": float(weights.min()), "coverage_max": float(weights.max()),
            "gap": gap, "spacing": rho * pitch, "sagitta": sagitta, "rho": rho,
            "slide": (rho * turns).tolist(), "ft": f[:, 0].tolist(), "fn": f[:, 1].tolist(),
            "friction": float(np.abs(f[:, 0]).max() / f[:, 1].mean()),
            "fn_ripple": float(np.ptp(f[:, 1]) / f[:, 1].mean())}


def _case(law, h, pressure, stretch, ratio):
    s = stretch * h
    pair = Pair(s, ratio * s, law, stretch)
    if law["kind"] != "node_pair":
        gap = pair.gap_at(pressure, 1e-6 * law["dhat"], law["dhat"])
    else:
        gap = pair.gap_at(pressure, 0.2 * law["law"].R, law["law"].rc)
    slides = np.linspace(0.0, 2 * s, SAMPLES)
    f = np.array([pair.forces(gap, t) for t in slides])
    return {"gap": gap, "spacing": s, "slide": slides.tolist(), "ft": f[:, 0].tolist(),
            "fn": f[:, 1].tolist(), "friction": float(np.abs(f[:, 0]).max() / f[:, 1].mean())}


def _barrier_law(kind, dhat, j0):
    """A barrier law of the given kind with the package's stiffness rule."""
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.contact.barrier_item import stiffness

    return {"kind": kind, "dhat": dhat,
            "stiffness": stiffness(dhat, PackingConfig().barrier_pressure, j0)}


def _laws(h, j0):
    from hydrogel_dolfinx.contact.node_pair import ContactLaw

    out = {"node pairs": {"kind": "node_pair", "law": ContactLaw(V0=h * h, R=0.6)}}
    for kind in ("barrier", "smooth-barrier"):
        for dhat in DHATS:
            out[f"{kind} {dhat:g}"] = _barrier_law(kind, dhat, j0)
    return out


def run(args) -> None:
    from hydrogel_dolfinx.monolith import free_swelling_ratio

    j0 = free_swelling_ratio(N_OMEGA)
    stretch = np.sqrt(j0)
    data = {"machine": harness.machine(), "j0": j0, "cases": []}
    for h in SPACINGS:
        for name, law in _laws(h, j0).items():
            for pressure in PRESSURES:
                for registry, ratio in (("commensurate", 1.0),
                                        ("incommensurate", INCOMMENSURATE)):
                    case = _case(law, h, pressure, stretch, ratio)
                    case.update(law=name, h=h, pressure=pressure, registry=registry,
                                dhat=law.get("dhat"))
                    print(f"{name:20s} h={h:<6g} p={pressure:<4g} {registry:15s} gap="
                          f"{case['gap']:.4f} friction={case['friction']:.3f}", flush=True)
                    data["cases"].append(case)
    data["curved"] = []
    for h in SPACINGS:
        for dhat in CURVED_DHATS:
            law = _barrier_law("smooth-barrier", dhat, j0)
            for pressure in PRESSURES:
                for registry, ratio in (("commensurate", 1.0),
                                        ("incommensurate", INCOMMENSURATE)):
                    case = _curved_case(law, h, pressure, stretch, ratio)
                    case.update(law=f"smooth-barrier {dhat:g}", h=h, pressure=pressure,
                                registry=registry, dhat=dhat)
                    print(f"curved {case['law']:20s} h={h:<6g} p={pressure:<4g} "
                          f"{registry:15s} gap/sagitta={case['gap'] / case['sagitta']:.2f} "
                          f"friction={case['friction']:.3g}", flush=True)
                    data["curved"].append(case)
    harness.write_data(NAME, data)


def _incommensurate(cases, case):
    """The incommensurate case of the same law, h and pressure as ``case``."""
    return next(d for d in cases if d["registry"] == "incommensurate"
                and all(d[k] == case[k] for k in ("law", "h", "pressure")))


def report(args) -> list[Path]:
    import matplotlib.pyplot as plt

    data = harness.read_data(NAME)
    cases = data["cases"]
    out = harness.output_dir(NAME)
    lines = [f"Flat-on-flat slide at a fixed gap (NΩ = 1/133, J0 = {data['j0']:.4f}; B "
             f"{LENGTH:g} long); the friction is max |F_t| / mean F_n over a slide of two node "
             f"spacings. Machine "
             f"{harness.machines_line(data)}.", ""]
    rows = []
    for c in cases:
        if c["registry"] != "commensurate":
            continue
        inc = _incommensurate(cases, c)
        scale = c["dhat"] if c["dhat"] else 0.6
        rows.append([c["law"], f"{c['h']:g}", f"{c['spacing']:.3f}", f"{c['pressure']:g}",
                     f"{c['gap']:.4f}", f"{c['gap'] / c['spacing']:.3f}",
                     f"{scale / c['spacing']:.2f}", f"{c['friction']:.3g}",
                     f"{inc['friction']:.3g}"])
    lines += harness.table(["law", "h (dry)", "spacing √J0·h", "p (NkT)", "gap", "gap/spacing",
                            "range/spacing (R or d̂)", "friction, commensurate",
                            "friction, incommensurate"], rows) + [""]
    lines += _curved_lines(data.get("curved", []))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, registry in zip(axes, ("commensurate", "incommensurate"), strict=True):
        for c in cases:
            if c["registry"] == registry and c["h"] == 0.07 and c["pressure"] == 3.0:
                s = np.asarray(c["slide"]) / c["spacing"]
                ax.plot(s, np.asarray(c["ft"]) / np.mean(c["fn"]), label=c["law"])
        ax.set(title=f"{registry}, h = 0.07, p = 3 NkT", xlabel="slide / node spacing")
        ax.axhline(0.0, color="0.7", lw=0.8)
    axes[0].set_ylabel("F_t / F_n")
    axes[0].legend(frameon=False)
    fig.tight_layout()
    paths = [harness.write_report(out / "contact_friction.md", lines, force=args.force),
             harness.save_figure(fig, out / "contact_friction.png")]
    if data.get("curved"):
        paths.append(_curved_figure(data["curved"], out / "contact_friction_curved.png"))
    return paths


def _curved_lines(cases) -> list[str]:
    if not cases:
        return []
    rows = []
    for c in cases:
        if c["registry"] != "commensurate":
            continue
        inc = _incommensurate(cases, c)
        rows.append([c["law"], f"{c['h']:g}", f"{c['pressure']:g}", f"{c['gap']:.4f}",
                     f"{c['sagitta']:.5f}", f"{c['gap'] / c['sagitta']:.1f}",
                     f"{c['coverage_min']:.3f}", f"{c['friction']:.3g}",
                     f"{c['fn_ripple']:.3g}", f"{inc['friction']:.3g}",
                     f"{inc['fn_ripple']:.3g}"])
    return [f"### Curved surfaces: the smooth barrier on a polygon of radius ρ = "
            f"{cases[0]['rho']:.3f}", "",
            "B's concave side turned about the centre of A at the clearance where the normal "
            "pressure is p at the start; friction = max |torque/ρ| / mean F_n over two node "
            "pitches, F_n ripple = (max − min)/mean of the normal force over the turn. The "
            "sagitta ρ(1 − cos(π/n_A)) is how far the polygon departs from its circle between "
            "nodes. \"Edge weights, least sum\": the smallest sum of the edge weights ω_e "
            "that a vertex at the clearance above A's nodes sees over the turn (1 on a "
            "straight surface; less above a node whose turn the ramps do not span, 0 where no "
            "edge of A is within the barrier's reach, e.g. above an edge midpoint the sagitta "
            "puts beyond d̂).", "",
            *harness.table(["law", "h (dry)", "p (NkT)", "clearance", "sagitta",
                            "clearance/sagitta", "edge weights, least sum",
                            "friction, commensurate",
                            "F_n ripple, commensurate", "friction, incommensurate",
                            "F_n ripple, incommensurate"], rows), ""]


def _curved_figure(cases, path: Path) -> Path:
    """Friction and normal-force ripple against clearance/sagitta, per h."""
    fig = harness.figure(figsize=(10, 3.8))
    axes = fig.subplots(1, 2, sharex=True)
    spacings = sorted({c["h"] for c in cases}, reverse=True)
    for registry, marker in (("commensurate", "o"), ("incommensurate", "s")):
        for color, h in enumerate(spacings):
            sel = sorted((c for c in cases if c["registry"] == registry and c["h"] == h
                          and c["pressure"] == 3.0), key=lambda c: c["gap"])
            ratio = [c["gap"] / c["sagitta"] for c in sel]
            for ax, key in zip(axes, ("friction", "fn_ripple"), strict=True):
                ax.loglog(ratio, [c[key] for c in sel], marker=marker, ms=4, color=f"C{color}",
                          ls="-" if registry == "commensurate" else ":",
                          label=f"h = {h:g}, {registry}")
    axes[0].set(xlabel="clearance / sagitta", ylabel="max |F_t| / F_n",
                title="smooth barrier on a curved polygon, p = 3 NkT")
    axes[1].set(xlabel="clearance / sagitta", ylabel="(max − min) F_n / mean F_n",
                title="points from left: d̂ = 0.003, 0.01, 0.03, 0.1")
    axes[0].legend(frameon=False, fontsize=7)
    fig.tight_layout()
    return harness.save_figure(fig, path)


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report))
