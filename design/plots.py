"""Design plots (PNG, matplotlib Agg): predicted vs target shape with voxels coloured by level, and a
run's fitness history.

Voxel colours follow the paper's Fig. 4a-c: one hue per magnetization direction (blue: level > 0,
magnetization along +X root -> tip; orange: level < 0), darker for larger |level| (|k|/n of M);
level 0 is light grey. The beam's drawn thickness is exaggerated (at least 3 % of L) so voxels read.
Files are written atomically (temp file + rename): a failed plot never leaves a half-written PNG.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib import colormaps  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import FancyArrowPatch, Polygon, Rectangle  # noqa: E402

from design.fileio import write_atomic  # noqa: E402

ZERO_COLOUR = "#e4e4e4"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def level_colour(level: int, layers: int) -> tuple[float, float, float, float] | str:
    """Blue for level > 0, orange for < 0, shaded by |level|/layers; grey for 0."""
    if level == 0:
        return ZERO_COLOUR
    frac = min(1.0, abs(level) / layers)
    cmap = colormaps["Blues" if level > 0 else "Oranges"]
    return cmap(0.3 + 0.65 * frac)


def _interp_centreline(x: np.ndarray, y: np.ndarray, s_query: np.ndarray) -> np.ndarray:
    seg = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s = s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(x))
    return np.column_stack([np.interp(s_query, s, x), np.interp(s_query, s, y)])


def _voxel_polygons(x_mm: np.ndarray, y_mm: np.ndarray, voxels: int, thickness_mm: float) -> list[np.ndarray]:
    """One quadrilateral strip per voxel along the centreline, offset +-t/2 along the normal."""
    polys = []
    for k in range(voxels):
        u = np.linspace(k / voxels, (k + 1) / voxels, 12)
        c = _interp_centreline(x_mm, y_mm, u)
        t = np.gradient(c, axis=0)
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
        nrm = np.column_stack([-t[:, 1], t[:, 0]]) * (thickness_mm / 2)
        polys.append(np.vstack([c + nrm, (c - nrm)[::-1]]))
    return polys


def shape_figure(
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    levels: Sequence[int],
    layers: int,
    target_xy_mm: np.ndarray | None = None,
    title: str = "",
    field_mT: float | None = None,
    field_angle_deg: float = 90.0,
    thickness_mm: float | None = None,
    subtitle: str = "",
    root_label: str = "root (clamped)",
    ground: np.ndarray | None = None,
    envelope: tuple[np.ndarray, np.ndarray] | None = None,
    envelope_label: str = "tolerance samples",
) -> Figure:
    """The deformed beam as coloured voxels, the target curve, and a strip of levels per voxel.
    ``ground`` (inchworm half model): (N,) bool, the nodes on the ground line y = 0, drawn with it.
    ``envelope``: (x, y) (K, N) mm each, shapes ordered by load (design.sensitivity.Sensitivity
    .envelope), drawn as a shaded band behind the beam with its two extreme shapes outlined."""
    x = np.asarray(x_mm, float)
    y = np.asarray(y_mm, float)
    m = len(levels)
    length = float(np.sum(np.hypot(np.diff(x), np.diff(y)))) or 1.0
    drawn_t = max(thickness_mm or 0.0, 0.03 * length)
    fig = Figure(figsize=(7.2, 6.4), dpi=120, layout="constrained")
    gs = fig.add_gridspec(2, 1, height_ratios=[5.0, 0.9])
    ax = fig.add_subplot(gs[0])
    strip = fig.add_subplot(gs[1])
    ax.plot([0, length], [0, 0], color="#b0b0b0", lw=1.0, ls=":", label="undeformed")
    if envelope is not None:
        envelope_band(ax, envelope[0], envelope[1], envelope_label)
    for lv, poly in zip(levels, _voxel_polygons(x, y, m, drawn_t)):
        ax.add_patch(Polygon(poly, closed=True, fc=level_colour(int(lv), layers), ec="#505050", lw=0.6))
    ax.plot(x, y, color="#1f1f1f", lw=0.8, ls="--", label="predicted centreline")
    if ground is not None:  # the ground, under the drawn beam (contact is of the centreline at y = 0)
        g = np.asarray(ground, bool)
        yg = -drawn_t / 2
        ax.axhline(yg, color="#6b4f2a", lw=1.2, zorder=1, label="ground")
        ax.axhspan(yg - 0.04 * length, yg, color="#d9c9a8", alpha=0.5, zorder=0, lw=0)
        if g[:-1].any():  # stretches as a line, isolated contact points as dots
            seg = np.zeros_like(g)
            seg[:-1] |= g[:-1] & g[1:]
            seg[1:] |= g[:-1] & g[1:]
            ax.plot(x, np.where(seg, yg, np.nan), color="#2ca02c", lw=3.0, zorder=7)
            pts = g & ~seg
            ax.plot(x[pts], np.full(int(pts.sum()), yg), ls="none", marker="o", ms=4, color="#2ca02c",
                    zorder=7)  # fmt: skip
            ax.plot([], [], color="#2ca02c", lw=3.0, marker="o", ms=4, label="on the ground")
    if target_xy_mm is not None:
        # targets start at (0, 0); draw them from the prediction's root (the inchworm's is raised)
        t = np.asarray(target_xy_mm, float) + np.array([x[0], y[0]])
        ax.plot(t[:, 0], t[:, 1], color="black", lw=2.0, label="target", zorder=5, alpha=0.85)
    ax.plot([x[0]], [y[0]], marker="s", color="black", ms=7, zorder=6)
    ax.annotate(root_label, (x[0], y[0]), xytext=(6, -14), textcoords="offset points", fontsize=8)
    ax.margins(0.06)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    if field_mT is not None:
        a = math.radians(field_angle_deg)
        ax.add_patch(
            FancyArrowPatch(
                (0.9, 0.12),
                (0.9 + 0.07 * math.cos(a), 0.12 + 0.07 * math.sin(a)),
                transform=ax.transAxes,
                arrowstyle="-|>",
                mutation_scale=14,
                color="#c0392b",
                lw=1.6,
            )
        )
        ax.text(
            0.9,
            0.07,
            f"B = {field_mT:g} mT",
            transform=ax.transAxes,
            ha="center",
            fontsize=8,
            color="#c0392b",
        )
    ax.set_title(title + (f"\n{subtitle}" if subtitle else ""), fontsize=10)
    for k, lv in enumerate(levels):
        strip.add_patch(Rectangle((k, 0), 1, 1, fc=level_colour(int(lv), layers), ec="#505050", lw=0.8))
        if m > 40:  # too narrow for text: the colours carry it
            continue
        arrow = "" if lv == 0 or m > 20 else ("\u2192" if lv > 0 else "\u2190")
        dark = abs(lv) / layers > 0.6
        strip.text(k + 0.5, 0.5, f"{int(lv):+d}{arrow}" if lv else "0", ha="center", va="center",
                   fontsize=8 if m <= 20 else 6, color="white" if dark else "black")  # fmt: skip
    strip.set_xlim(0, m)
    strip.set_ylim(0, 1)
    strip.set_yticks([])
    step = max(1, m // 20)
    strip.set_xticks(np.arange(m)[::step] + 0.5, [str(i + 1) for i in range(m)][::step], fontsize=7)
    strip.set_xlabel(
        f"voxel (root \u2192 tip); level k: |k|/{layers} M, blue = along +X, orange = along \u2212X"
    )
    return fig


ENVELOPE_FILL = "#9ecae1"
ENVELOPE_EDGE = "#3182bd"


def envelope_band(ax, xs: np.ndarray, ys: np.ndarray, label: str = "tolerance samples") -> None:
    """The region swept by the shapes (K, N) ordered by load: the strip between each pair of
    neighbours filled in one opaque light colour (no alpha build-up where strips overlap) behind
    everything else (zorder 0.5), the lowest- and highest-load shapes outlined above the beam."""
    xs, ys = np.atleast_2d(np.asarray(xs, float)), np.atleast_2d(np.asarray(ys, float))
    for k in range(len(xs) - 1):
        poly = np.vstack([np.column_stack([xs[k], ys[k]]), np.column_stack([xs[k + 1], ys[k + 1]])[::-1]])
        ax.add_patch(Polygon(poly, closed=True, fc=ENVELOPE_FILL, ec=ENVELOPE_FILL, lw=0.8, zorder=0.5))
    # the extreme shapes drawn over the beam too: a robust design's band can be thinner than the beam
    ax.plot(xs[0], ys[0], color=ENVELOPE_EDGE, lw=0.9, ls="-.", zorder=6.5, label="lowest load")
    ax.plot(xs[-1], ys[-1], color=ENVELOPE_EDGE, lw=0.9, ls=(0, (1, 1)), zorder=6.5, label="highest load")
    ax.add_patch(Rectangle((0, 0), 0, 0, fc=ENVELOPE_FILL, ec="none", label=f"envelope: {label}"))


def history_figure(
    gen: Sequence[int],
    best: Sequence[float],
    mean: Sequence[float] | None = None,
    evals: Sequence[int] | None = None,
    title: str = "",
    xlabel: str = "generation",
    ylabel: str = "fitness (RMS distance / L)",
) -> Figure:
    """Best (and mean of converged) fitness per generation, log scale; evaluations on a twin axis."""
    fig = Figure(figsize=(6.4, 4.0), dpi=120, layout="constrained")
    ax = fig.add_subplot()
    g = np.asarray(gen, float)
    ax.plot(g, best, color="#1f77b4", lw=2.0, marker="o", ms=3, label="best")
    if mean is not None:
        mv = np.asarray(mean, float)
        ax.plot(g, mv, color="#ff7f0e", lw=1.2, label="mean (converged)")
    vals = np.asarray(list(best) + ([] if mean is None else [v for v in mean if np.isfinite(v)]), float)
    if vals.size and np.all(vals > 0):
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    if evals is not None:
        ax2 = ax.twinx()
        ax2.plot(g, evals, color="#7f7f7f", lw=1.0, ls=":", label="rod evaluations")
        ax2.set_ylabel("rod evaluations (cumulative)", color="#7f7f7f")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper right")
    else:
        ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    return fig


def _state_panel(ax, xy, levels, layers, outcome, target_xy, drawn_t: float, index: int) -> None:
    """One state: the deformed beam, its goal drawn (target curve, flat band, clearance line, tip
    circle), the field arrow, the verdict in the title."""
    st, g = outcome.state, outcome.state.goal
    x, y = np.asarray(xy[0], float), np.asarray(xy[1], float)
    L = float(np.sum(np.hypot(np.diff(x), np.diff(y)))) or 1.0
    ax.plot([0, L], [0, 0], color="#b0b0b0", lw=1.0, ls=":")
    for lv, poly in zip(levels, _voxel_polygons(x, y, len(levels), drawn_t)):
        ax.add_patch(Polygon(poly, closed=True, fc=level_colour(int(lv), layers), ec="#505050", lw=0.6))
    ax.plot(x, y, color="#1f1f1f", lw=0.8, ls="--")
    goal_style = dict(color="#2ca02c", lw=1.6, zorder=5)
    if target_xy is not None:
        t = np.asarray(target_xy, float)
        ax.plot(t[:, 0], t[:, 1], label="target", **goal_style)
    elif g.kind == "flat":
        ax.axhspan(-g.flat_max_mm, g.flat_max_mm, color="#2ca02c", alpha=0.18, lw=0, label=f"|y| <= {g.flat_max_mm:g} mm")
    elif g.kind == "clearance":
        ax.axvline(L - g.clearance_min_mm, ls="--", label=f"tip x <= L - {g.clearance_min_mm:g} mm", **goal_style)
    elif g.kind == "clearance_max":
        ax.axvline(L - g.clearance_max_mm, ls="--", label=f"tip x >= L - {g.clearance_max_mm:g} mm", **goal_style)
    else:
        from matplotlib.patches import Circle

        ax.add_patch(Circle(g.tip_mm, g.tip_tolerance_mm, fc="none", ec="#2ca02c", lw=1.6, zorder=5))
        ax.plot(*g.tip_mm, marker="+", color="#2ca02c", ms=9, label="tip goal")
    ax.plot([0], [0], marker="s", color="black", ms=6, zorder=6)
    a = math.radians(st.angle_deg)
    sgn = 1.0 if st.field_mT >= 0 else -1.0
    ax.add_patch(FancyArrowPatch((0.88, 0.15), (0.88 + sgn * 0.08 * math.cos(a), 0.15 + sgn * 0.08 * math.sin(a)),
                                 transform=ax.transAxes, arrowstyle="-|>", mutation_scale=14, color="#c0392b", lw=1.6))
    ax.text(0.88, 0.03, f"B {st.field_mT:+g} mT at {st.angle_deg:g} deg", transform=ax.transAxes, ha="center",
            fontsize=7, color="#c0392b")  # fmt: skip
    verdict = {True: "met", False: "NOT met", None: "scored"}[outcome.satisfied]
    ax.set_title(
        f"{st.title(index)}: {g.label} ({verdict})\nmeasured {outcome.measured_mm:.3g} mm, score {outcome.fitness:.3g}, "
        f"weight {st.weight:g}", fontsize=9,
    )  # fmt: skip
    ax.margins(0.08)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm, along the beam)")
    ax.set_ylabel("y (mm)")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="upper left", fontsize=7, framealpha=0.85)


def states_figure(
    shapes: Sequence[tuple[np.ndarray, np.ndarray]],
    levels: Sequence[int],
    layers: int,
    outcomes: Sequence,
    targets_xy: Sequence[np.ndarray | None],
    thickness_mm: float,
    title: str = "",
) -> Figure:
    """A multi-state design: one panel per state (design.multistate.StateOutcome each), field named."""
    k = len(shapes)
    cols = min(k, 3)
    rows = math.ceil(k / cols)
    fig = Figure(figsize=(4.6 * cols, 4.2 * rows + 0.4), dpi=110, layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for i, (xy, out, txy) in enumerate(zip(shapes, outcomes, targets_xy)):
        L = float(np.sum(np.hypot(np.diff(xy[0]), np.diff(xy[1])))) or 1.0
        _state_panel(axes[i // cols][i % cols], xy, levels, layers, out, txy, max(thickness_mm, 0.03 * L), i)
    for j in range(k, rows * cols):
        axes[j // cols][j % cols].set_axis_off()
    fig.suptitle(title + "\nlevels " + " ".join(f"{int(v):+d}" for v in levels), fontsize=10)
    return fig


def front_figure(scores: np.ndarray, front: np.ndarray, labels: Sequence[str], title: str = "") -> Figure:
    """Two states' scores: every design evaluated (grey) and the Pareto front (red, joined)."""
    fig = Figure(figsize=(6.0, 5.0), dpi=120, layout="constrained")
    ax = fig.add_subplot()
    s = np.asarray(scores, float)
    f = np.asarray(front, float)
    ax.scatter(s[:, 0], s[:, 1], s=4, color="#b0b0b0", label=f"evaluated ({len(s):,})", zorder=1)
    order = np.argsort(f[:, 0])
    ax.plot(f[order, 0], f[order, 1], color="#c0392b", marker="o", ms=5, lw=1.2, label=f"front ({len(f)})", zorder=3)
    ax.set_xlabel(f"{labels[0]} score")
    ax.set_ylabel(f"{labels[1]} score")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    return fig


def figure_png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def save_png(fig: Figure, path: str | Path) -> None:
    """Render to memory first, then write atomically: never a half-written file."""
    write_atomic(path, figure_png_bytes(fig))


__all__ = [
    "PNG_SIGNATURE",
    "envelope_band",
    "figure_png_bytes",
    "history_figure",
    "level_colour",
    "front_figure",
    "save_png",
    "shape_figure",
    "states_figure",
]
