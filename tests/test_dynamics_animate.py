"""Gait pictures (design/dynamics/animate.py): GIFs read back with PIL (frame count and size), PNGs
real images, nothing left behind on failure. Results are built from synthetic arrays (no run)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from design.dynamics.animate import animate_ground, animate_legged, plot_contact_timeline, plot_trajectory
from design.fieldprogram import square, triangle

pytest.importorskip("elastica", reason="pyelastica (the 'dynamics' extra) is not installed")

from design.dynamics.ground import GroundResult  # noqa: E402
from design.dynamics.legged import PAPER_DOG_BODY, LeggedResult, LeggedSettings, _half_cycles  # noqa: E402


def dog_result(k: int = 21) -> LeggedResult:
    ts = np.linspace(0.0, 1.0, k)
    names, legs, n = ("FR", "FL", "RR", "RL"), 4, 5
    nodes = np.zeros((k, legs, 3, n + 1))
    for j, x0 in enumerate((10.5, 10.5, -10.5, -10.5)):
        nodes[:, j, 0, :] = x0 + 3.0 * np.sin(2 * np.pi * ts)[:, None] * np.linspace(0, 1, n + 1)
        nodes[:, j, 1, :] = np.linspace(20.0, 0.3, n + 1)[None, :]
    clr = np.where((np.arange(legs) % 3 == 0)[None, :] == (ts < 0.5)[:, None], 1.5, -0.01)
    contact = clr < 0.05
    prog = square(75.0, 1.0, 1)
    return LeggedResult(
        times_s=ts, leg_names=names, body_mm=np.column_stack([ts, np.full(k, 20.0), np.zeros(k)]),
        pitch_deg=np.zeros(k), roll_deg=np.zeros(k), foot_mm=nodes[:, :, :, -1], clearance_mm=clr,
        normal_N=np.where(contact, 1e-3, 0.0), contact=contact, nodes_mm=nodes,
        half_cycles=_half_cycles(ts, names, ("FR+RL", "FL+RR", "FL+RR", "FR+RL"), clr, contact, prog,
                                 LeggedSettings()),
        delta_mm=(1.0,), total_weight_N=7e-3, body=PAPER_DOG_BODY, steps=1, dt_s=1e-5, wall_s=0.0,
    )  # fmt: skip


@pytest.mark.slow
def test_dog_gif_has_the_frames_and_size_asked(tmp_path):
    out = animate_legged(dog_result(), square(75.0, 1.0, 1), tmp_path / "dog.gif", frames=7, dpi=50)
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 7
        assert im.size == (400, 180)  # figsize (8, 3.6) in at 50 dpi
    assert [p.name for p in tmp_path.iterdir()] == ["dog.gif"]  # no temp file left


@pytest.mark.slow
def test_inchworm_gif_and_the_pngs(tmp_path):
    k, n = 11, 10
    ts = np.linspace(0.0, 1.0, k)
    x = np.linspace(-25.0, 25.0, n + 1)
    nodes = np.stack([np.stack([x, 8.0 * np.sin(np.pi * t) * np.cos(np.pi * x / 50.0)]) for t in ts])
    worm = GroundResult(
        times_s=ts, centroid_x_mm=np.zeros(k), height_mm=nodes[:, 1].max(axis=1), delta_mm=(0.0,),
        peak_height_mm=8.0, x_mm=x, y_mm=nodes[-1, 1], steps=1, dt_s=1e-5, wall_s=0.0, nodes_mm=nodes,
    )  # fmt: skip
    out = animate_ground(worm, triangle(150.0, 1.0, 1), tmp_path / "worm.gif", frames=5, dpi=50)
    with Image.open(out) as im:
        assert im.n_frames == 5 and im.size == (400, 160)
    res = dog_result()
    for png in (
        plot_contact_timeline(res, tmp_path / "timeline.png"),
        plot_trajectory(res, tmp_path / "traj.png"),
    ):
        with Image.open(png) as im:
            im.verify()
            assert im.format == "PNG" and im.size[0] > 100 and im.size[1] > 50
    no_nodes = GroundResult(ts, np.zeros(k), np.zeros(k), (), 0.0, x, x, 1, 1e-5, 0.0)
    with pytest.raises(ValueError, match="no node positions"):
        animate_ground(no_nodes, triangle(150.0, 1.0, 1), tmp_path / "none.gif")
    assert not (tmp_path / "none.gif").exists()
