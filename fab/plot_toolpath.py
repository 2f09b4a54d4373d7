"""PNG of a compiled toolpath: the filaments of each layer, coloured by magnetization, and the levels.

One panel per layer (X along the beam, Y across, whole plate), each deposited filament drawn as a
strip of the filament width: blue = magnetised toward +X, orange = toward -X, grey = inactive ink;
travel moves of that layer faint. A top strip shows each beam's design levels with the paper's
Fig. 4a-c shading (darker = denser: |level| / n; blue +X, orange -X, white 0), each beam at its own
X and in the row of its place in its column, so a plate that wrapped into columns reads as it lies.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from fab.profiles import Profile  # noqa: E402
from fab.toolpath import Print, ToolChange, Toolpath, Travel  # noqa: E402

PLUS_X = "#1f4e9c"  # dark blue: magnetised toward +X
MINUS_X = "#d9640f"  # dark orange: toward -X
INACTIVE = "#9e9e9e"


def _mag_sign(op: Print, profile: Profile) -> int:
    if op.ink != "magnetic":
        return 0
    ink = profile.inks[profile.tools[op.tool].ink]
    sign = (
        ink.direction_sign
        if ink.magnetised
        else next(i for i in profile.inks.values() if i.magnetised).direction_sign
    )
    return sign * (1 if op.end[0] > op.start[0] else -1)


def level_colour(level: int, layers: int) -> tuple[float, float, float]:
    """Fig. 4a-c shading: white at 0, toward dark blue (+X) / dark orange (-X) with |level| / n."""
    if level == 0:
        return (1.0, 1.0, 1.0)
    base = to_rgb(PLUS_X if level > 0 else MINUS_X)
    f = abs(level) / layers
    return tuple(1.0 - f * (1.0 - c) for c in base)


def render_png(toolpath: Toolpath, profile: Profile, *, title: str | None = None, dpi: int = 110) -> bytes:
    """Render the toolpath plot and return the PNG bytes (nothing is written)."""
    beams = toolpath.beams
    n_layers = max(b.layers for b in beams)
    pitch = profile.process.filament_width_mm
    x_lo = min(b.origin_mm[0] for b in beams) - 2.0
    x_hi = max(b.origin_mm[0] + b.length_mm for b in beams) + 2.0
    y_lo = min(b.origin_mm[1] for b in beams) - 1.0
    y_hi = max(b.origin_mm[1] + b.width_mm for b in beams) + 1.0
    plate_h = y_hi - y_lo
    width_in = 11.0
    scale = (width_in - 1.5) / (x_hi - x_lo)
    panel_h = max(0.9, min(4.0, plate_h * scale)) + 0.45
    rows = strip_rows(beams)
    strip_h = 0.35 * (max(rows) + 1) + 0.6
    fig_h = strip_h + n_layers * panel_h + 0.6
    fig, axes = plt.subplots(
        n_layers + 1,
        1,
        figsize=(width_in, fig_h),
        gridspec_kw={"height_ratios": [strip_h] + [panel_h] * n_layers},
        squeeze=False,
        sharex=True,
    )
    axes = axes[:, 0]
    _levels_strip(axes[0], beams, rows, x_lo, x_hi)
    polys: dict[int, list] = {k: [] for k in range(n_layers)}
    colours: dict[int, list] = {k: [] for k in range(n_layers)}
    travels: dict[int, list] = {k: [] for k in range(n_layers)}
    pos = toolpath.start
    tool = toolpath.start_tool
    for op in toolpath.ops:
        if isinstance(op, ToolChange):
            old = profile.tools[tool].offset_mm
            pos = tuple(pos[i] + old[i] - op.offset_mm[i] for i in range(3))
            tool = op.to_tool
        elif isinstance(op, Travel):
            k = op.prov.layer
            if k is not None and k < n_layers:
                travels[k].append([(pos[0], pos[1]), (op.to[0], op.to[1])])
            pos = op.to
        elif isinstance(op, Print):
            k = op.prov.layer
            pos = op.end
            if k is None or k >= n_layers:
                continue
            (x0, y0, _), (x1, y1, _) = op.start, op.end
            h = pitch / 2.0
            if abs(x1 - x0) >= abs(y1 - y0):
                a, b = sorted((x0, x1))
                polys[k].append([(a, y0 - h), (b, y0 - h), (b, y1 + h), (a, y1 + h)])
            else:
                a, b = sorted((y0, y1))
                polys[k].append([(x0 - h, a), (x0 + h, a), (x1 + h, b), (x1 - h, b)])
            s = _mag_sign(op, profile)
            colours[k].append(PLUS_X if s > 0 else MINUS_X if s < 0 else INACTIVE)
    for k in range(n_layers):
        ax = axes[k + 1]
        if travels[k]:
            ax.add_collection(LineCollection(travels[k], colors="#000000", linewidths=0.4, alpha=0.12))
        ax.add_collection(
            PolyCollection(polys[k], facecolors=colours[k], edgecolors="white", linewidths=0.25)
        )
        for b in beams:
            bx, by = b.origin_mm
            ax.add_patch(plt.Rectangle((bx, by), b.length_mm, b.width_mm, fill=False, lw=0.6, ec="#333333"))
        ax.set_xlim(x_lo, x_hi)
        ax.set_ylim(y_lo, y_hi)
        ax.set_ylabel("Y (mm)")
        zs = sorted({round((k + 1) * b.layer_height_mm, 3) for b in beams if k < b.layers})
        ax.set_title(f"layer {k}: Z = {', '.join(f'{z:g}' for z in zs)} mm", fontsize=9, loc="left")
    axes[-1].set_xlabel("X (mm), root -> tip")
    handles = [
        Patch(color=PLUS_X, label="magnetised, M along +X"),
        Patch(color=MINUS_X, label="magnetised, M along -X"),
        Patch(color=INACTIVE, label="inactive ink"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
    meta = toolpath.meta or {}
    fig.suptitle(
        title or f"{_plate_name(beams)} on {toolpath.profile} (policy {meta.get('policy', '?')})",
        fontsize=10,
    )
    # a tall plate (many beams or columns): keep the legend and title bands a fixed height in inches;
    # as fractions of the figure they gape at the bottom and let the title run into the levels strip
    tall = fig_h > 8.0
    fig.tight_layout(rect=(0, 0.25 / fig_h if tall else 0.035, 1, 1 - 0.3 / fig_h if tall else 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def strip_rows(beams: Sequence) -> list[int]:
    """Row of each beam in the levels strip: its place in its column (beams sharing a root X, counted
    up in Y), so a plate that wrapped into columns is drawn as it lies, beam 0 at the bottom."""
    out = []
    for b in beams:
        same_col = [c for c in beams if abs(c.origin_mm[0] - b.origin_mm[0]) < 1e-9]
        out.append(sum(1 for c in same_col if c.origin_mm[1] < b.origin_mm[1]))
    return out


def _plate_name(beams: Sequence) -> str:
    """The beams' names, or for a big plate how many there are, the first and last, and the columns."""
    if len(beams) <= 4:
        return ", ".join(b.name for b in beams)
    cols = len({b.origin_mm[0] for b in beams})
    in_cols = f" in {cols} columns" if cols > 1 else ""
    return f"{len(beams)} beams ({beams[0].name} ... {beams[-1].name}){in_cols}"


def _levels_strip(ax, beams: Sequence, rows: Sequence[int], x_lo: float, x_hi: float) -> None:
    """Design levels per voxel, one row per place in a column, with the Fig. 4a-c shading and the level
    written in."""
    for r, b in zip(rows, beams):
        y = r  # beam 0 at the bottom, as on the plate panels
        for i, lv in enumerate(b.levels):
            x = b.origin_mm[0] + i * b.voxel_length_mm
            ax.add_patch(
                plt.Rectangle(
                    (x, y), b.voxel_length_mm, 0.8, fc=level_colour(lv, b.layers), ec="#555555", lw=0.4
                )
            )
            if b.voxel_length_mm * 9.5 / (x_hi - x_lo) > 0.14:  # enough room for the number
                ax.text(
                    x + b.voxel_length_mm / 2,
                    y + 0.4,
                    f"{lv:+d}" if lv else "0",
                    ha="center",
                    va="center",
                    fontsize=7,
                )
        ax.text(b.origin_mm[0] - 0.5, y + 0.4, b.name, ha="right", va="center", fontsize=7)
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(-0.1, max(rows) + 1)
    ax.set_yticks([])
    ax.tick_params(axis="x", which="both", bottom=False, labelbottom=False)
    ax.set_title("design levels (shade = |level| / n; blue +X, orange -X)", fontsize=9, loc="left")
    for side in ("top", "right", "left", "bottom"):
        ax.spines[side].set_visible(False)


def plot_toolpath(toolpath: Toolpath, profile: Profile, path, **kw) -> None:
    """Render and write the PNG atomically."""
    from design.fileio import write_atomic

    write_atomic(path, render_png(toolpath, profile, **kw))
