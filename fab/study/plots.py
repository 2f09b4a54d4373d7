"""Pictures and the HTML report of the voxel-length study (Fig. 4f): fitness and print time (merged
and one voxel at a time) against voxel length, and the time's breakdown per length."""

from __future__ import annotations

from typing import TYPE_CHECKING

from fab.report import LABELS, Chart, Report, Table, Text, _png

if TYPE_CHECKING:
    from fab.study.voxel_length import VoxelLengthStudy


def study_figure_png(study: VoxelLengthStudy) -> bytes:
    """Three panels: fitness, print time (merged, naive) and the stacked time breakdown per length."""
    import matplotlib.pyplot as plt

    from fab.timing import TimeEstimate

    pts = list(study.points)[::-1]  # finest first, as the paper's x axis
    xs = [p.voxel_length_mm for p in pts]
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(15, 4.2))
    a1.plot(xs, [100 * p.fitness for p in pts], "o-", color="#2b6cb0")
    for x, p in zip(xs, pts):
        a1.annotate(f"{100 * p.fitness:.3f}", (x, 100 * p.fitness), textcoords="offset points", xytext=(4, 4),
                    fontsize=8)  # fmt: skip
    a1.set(xlabel="voxel length (mm)", ylabel="fitness (% RMS/L, lower is better)", title="Shape error")
    a2.plot(xs, [p.merged.total_s / 60 for p in pts], "o-", label="merged (voxfab compiler)")
    a2.plot(xs, [p.naive.total_s / 60 for p in pts], "s--", label="one voxel at a time")
    a2.set(xlabel="voxel length (mm)", ylabel="print time (min)", title=f"Print time on {study.profile}")
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.set_xscale("log")
        ax.set_xticks(xs, [f"{x:g}" for x in xs])
        ax.minorticks_off()
        ax.grid(alpha=0.3)
    labels, bottom_m, bottom_n = [f"{x:g}" for x in xs], [0.0] * len(pts), [0.0] * len(pts)
    idx = range(len(pts))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for c, k in enumerate(TimeEstimate.CATEGORIES):
        m = [getattr(p.merged, k) / 60 for p in pts]
        n = [getattr(p.naive, k) / 60 for p in pts]
        if not any(m) and not any(n):
            continue
        col = colours[c % len(colours)]
        a3.bar([i - 0.2 for i in idx], m, 0.38, bottom=bottom_m, color=col, label=LABELS[k])
        a3.bar([i + 0.2 for i in idx], n, 0.38, bottom=bottom_n, color=col, hatch="//", alpha=0.6)
        bottom_m = [b + v for b, v in zip(bottom_m, m)]
        bottom_n = [b + v for b, v in zip(bottom_n, n)]
    a3.set_xticks(list(idx), labels)
    a3.set(xlabel="voxel length (mm): merged | one voxel at a time (hatched)", ylabel="time (min)",
           title="Print-time breakdown")  # fmt: skip
    a3.legend(fontsize=7, bbox_to_anchor=(1.01, 1.0), loc="upper left", frameon=False)
    a3.grid(axis="y", alpha=0.3)
    from fab.study.voxel_length import inputs_text

    given = inputs_text(study.inputs)
    fig.suptitle(
        f"{study.target}: each voxel length designed anew (seed {study.seed}"
        + (f"; {given}" if given else "") + "), paper Fig. 4f"
    )
    return _png(fig)


def study_report(study: VoxelLengthStudy, png: bytes) -> Report:
    """The HTML report: what was done, the figure, the table, the breakdown and the ratio explained."""
    from fab.study.voxel_length import breakdown_table, inputs_text, table_columns, table_rows

    rep = Report(f"voxfab study voxel-length: {study.target} on {study.profile}")
    rep.add(
        Text(
            f"Each voxel length is designed anew (coarsest first; each seeded with every coarser design "
            f"whose voxel length divides it, then climbed to a single-voxel local optimum, seed "
            f"{study.seed}), then compiled, checked and timed on profile {study.profile} (policy "
            f"{study.policy}): merged (adjacent same-direction voxels in one filament, voxfab's compiler) "
            f"and one voxel at a time (the compiler's naive layout)."
            + (f" Designed with {inputs_text(study.inputs)}." if study.inputs else "")
        ),
        Chart("Fitness and print time against voxel length", png, "voxel_length"),
        Table("Fitness and print time per voxel length", table_columns(study), table_rows(study)),
    )
    cols, rows = breakdown_table(study)
    rep.add(Table("Print-time breakdown (s)", cols, rows), Text(study.explanation()))
    return rep
