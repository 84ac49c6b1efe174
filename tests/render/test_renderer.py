"""Tests of rfs_swarm_env.render.renderer: frames, positions, clipping, ellipses, heat map."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.render.renderer import SwarmRenderer
from rfs_swarm_env.render.scene import Scene
from rfs_swarm_env.render.style import (
    BACKGROUND_COLOUR,
    ESTIMATE_COLOUR,
    GROUP_PALETTE,
    TARGET_COLOUR,
    UNASSIGNED_COLOUR,
    group_colours,
)

BOUNDS = (0.0, 10.0, 0.0, 10.0)


def plain_renderer(**kw: object) -> SwarmRenderer:
    """An rgb_array renderer without grid, so that only the scene's content is drawn."""
    opts: dict[str, object] = {"show_grid": False}
    opts.update(kw)
    return SwarmRenderer("rgb_array", 200, 200, **opts)  # type: ignore[arg-type]


def scene(positions: object = (), labels: object = (), **kw: object) -> Scene:
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    grp = np.asarray(labels, dtype=np.int64).reshape(-1)
    return Scene(BOUNDS, pos, grp, kw.pop("n_groups", 2), **kw)  # type: ignore[arg-type]


def mask_of(frame: np.ndarray, colour: tuple[int, int, int] | np.ndarray) -> np.ndarray:
    return np.all(frame == np.asarray(colour, dtype=np.uint8), axis=-1)


def expected_pixel(x: float, y: float, width: int, height: int, top: int) -> tuple[int, int]:
    """Hand-derived pixel (row, col) of a world point in BOUNDS: square arena fitted below the
    legend band of ``top`` px and centred, y up."""
    s = min(width / 10.0, (height - top) / 10.0)
    col = (width - 10.0 * s) / 2 + s * x
    row = top + (height - top - 10.0 * s) / 2 + s * (10.0 - y)
    return int(np.floor(row)), int(np.floor(col))


# ----------------------------------------------------------------------------- frames
@pytest.mark.parametrize(("width", "height"), [(640, 640), (320, 200), (201, 333)])
def test_frame_shape_and_dtype(width: int, height: int) -> None:
    r = SwarmRenderer("rgb_array", width, height)
    frame = r.render(scene([[5, 5]], [0]))
    assert isinstance(frame, np.ndarray)
    assert frame.shape == (height, width, 3)
    assert frame.dtype == np.uint8
    assert frame.flags.c_contiguous and frame.flags.writeable
    r.close()


def test_agent_appears_at_its_pixel_in_its_group_colour_and_nowhere_else() -> None:
    r = plain_renderer(agent_radius=3.0)
    x, y = 2.5, 7.5
    frame = r.render(scene([[x, y]], [1]))
    row, col = expected_pixel(x, y, 200, 200, r.legend_height)
    colour = GROUP_PALETTE[1]
    assert np.array_equal(frame[row, col], colour)
    rows, cols = np.nonzero(mask_of(frame, colour))
    assert rows.size >= 20  # a disc of radius 3 px has 29 pixels
    assert np.max(np.hypot(rows - row, cols - col)) <= 3.0 + 1e-9
    # no other group's colour anywhere
    for k in (0, 2, 3, 4, 5, 6):
        assert not mask_of(frame, GROUP_PALETTE[k]).any()


def test_y_axis_points_up_and_x_to_the_right() -> None:
    r = plain_renderer()
    f_lo = r.render(scene([[2.0, 2.0]], [0]))
    f_hi = r.render(scene([[8.0, 8.0]], [0]))
    (r_lo, c_lo), (r_hi, c_hi) = (
        np.argwhere(mask_of(f, GROUP_PALETTE[0])).mean(axis=0) for f in (f_lo, f_hi)
    )
    assert r_hi < r_lo - 50 and c_hi > c_lo + 50


def test_groups_get_distinct_colours_and_unassigned_is_grey() -> None:
    r = plain_renderer()
    frame = r.render(scene([[2, 2], [5, 5], [8, 8]], [0, 1, -1], n_groups=2))
    for pos, colour in (((2, 2), GROUP_PALETTE[0]), ((5, 5), GROUP_PALETTE[1])):
        row, col = expected_pixel(*pos, 200, 200, r.legend_height)
        assert np.array_equal(frame[row, col], colour)
    row, col = expected_pixel(8, 8, 200, 200, r.legend_height)
    assert tuple(frame[row, col]) == UNASSIGNED_COLOUR
    np.testing.assert_array_equal(group_colours(np.array([0, 8, -1]))[1], GROUP_PALETTE[1])
    assert tuple(group_colours(np.array([-3]))[0]) == UNASSIGNED_COLOUR


def test_agents_far_outside_do_not_crash_and_draw_nothing() -> None:
    r = plain_renderer()
    empty = r.render(scene())
    far = [[1e6, 5.0], [-1e300, 1e300], [5.0, -1e308], [1e308, 1e308], [-30.0, 40.0]]
    frame = r.render(scene(far, [0, 1, 2, 3, 0]))
    top = r.legend_height  # the legend's agent count differs
    np.testing.assert_array_equal(frame[top:], empty[top:])


def test_degenerate_and_far_mixtures_do_not_crash() -> None:
    singular = GaussianMixture(
        np.array([1.0, 2.0, 0.0]),
        np.array([[5.0, 5.0], [1e300, -1e300], [5.0, 5.0]]),
        np.array([np.zeros((2, 2)), np.eye(2) * 1e300, -np.eye(2)]),
        validate=False,
    )
    sc = scene([[5.0, 5.0]], [0], targets=singular, estimate=singular, groups=singular)
    frame = SwarmRenderer("rgb_array", 120, 120, show_heatmap=True).render(sc)
    assert frame.shape == (120, 120, 3)


def test_agents_on_the_edge_are_clipped_not_dropped() -> None:
    r = plain_renderer()
    frame = r.render(scene([[0.0, 0.0], [10.0, 10.0], [10.05, 5.0]], [0, 0, 0]))
    assert mask_of(frame, GROUP_PALETTE[0]).sum() > 10


def test_empty_scene_is_background_only() -> None:
    r = plain_renderer()
    zero = GaussianMixture.empty(2)
    frame = r.render(scene(targets=zero, estimate=zero, groups=zero))
    row, col = expected_pixel(5, 5, 200, 200, r.legend_height)
    assert tuple(frame[row, col]) == BACKGROUND_COLOUR
    assert not any(mask_of(frame, c).any() for c in GROUP_PALETTE)
    assert not mask_of(frame, ESTIMATE_COLOUR).any()


def test_targets_cross_and_ellipse() -> None:
    r = plain_renderer(ellipse_sigma=2.0)
    tgt = GaussianMixture(np.ones(1), np.array([[5.0, 5.0]]), np.eye(2)[None] * 0.25)
    frame = r.render(scene(targets=tgt))
    tr = r.transform(BOUNDS)
    row, col = expected_pixel(5, 5, 200, 200, r.legend_height)
    assert tuple(frame[row, col]) == TARGET_COLOUR  # centre of the cross
    black = np.argwhere(mask_of(frame[r.legend_height :], TARGET_COLOUR))
    black[:, 0] += r.legend_height
    dist = np.hypot(black[:, 0] - row, black[:, 1] - col)
    radius = 2.0 * 0.5 * tr.scale  # 2 sigma, sigma = 0.5 m
    on_ellipse = np.abs(dist - radius) <= 2.0
    in_cross = dist <= 8.0
    assert np.all(on_ellipse | in_cross)
    assert on_ellipse.sum() > 2 * np.pi * radius * 0.9  # a closed outline


def test_estimate_ellipses_opacity_by_weight_and_toggle() -> None:
    covs = np.eye(2)[None].repeat(2, 0) * 0.3
    est = GaussianMixture(np.array([4.0, 0.4]), np.array([[3.0, 5.0], [7.0, 5.0]]), covs)
    top = plain_renderer().legend_height
    on = plain_renderer(show_estimate=True).render(scene(estimate=est))[top:]
    off = plain_renderer(show_estimate=False).render(scene(estimate=est))[top:]
    assert mask_of(on, ESTIMATE_COLOUR).any()  # heaviest component: fully opaque
    assert not (off != np.uint8(255)).any(axis=-1)[30:140, 20:180].any()
    # darkness of each ellipse: the light one is blended (0.15 + 0.85 * 0.4 = 0.49 opaque)

    def darkness(x: float) -> int:
        row, col = expected_pixel(x, 5.0, 200, 200, top)
        row -= top
        return 255 - int(on[row - 30 : row + 30, col - 30 : col + 30].min())

    dark_left, dark_right = darkness(3.0), darkness(7.0)
    expected_right = 0.49 * (255 - min(ESTIMATE_COLOUR))
    assert dark_left == 255 - min(ESTIMATE_COLOUR)
    assert abs(dark_right - expected_right) <= 2


def test_group_ellipses_in_group_colour() -> None:
    groups = GaussianMixture(
        np.array([10.0, 0.0, 5.0]),
        np.array([[3.0, 3.0], [5.0, 5.0], [7.0, 7.0]]),
        np.eye(2)[None].repeat(3, 0) * 0.2,
    )
    frame = plain_renderer().render(scene(groups=groups, n_groups=3))
    assert mask_of(frame, GROUP_PALETTE[0]).sum() > 30
    assert not mask_of(frame, GROUP_PALETTE[1]).any()  # weight 0: empty group not drawn
    assert mask_of(frame, GROUP_PALETTE[2]).sum() > 30


def test_heatmap_on_and_off() -> None:
    est = GaussianMixture(np.array([20.0]), np.array([[7.0, 3.0]]), np.eye(2)[None] * 0.5)
    sc = scene(estimate=est)
    kw = {"show_estimate": False}
    off = plain_renderer(show_heatmap=False, **kw).render(sc)
    on = plain_renderer(show_heatmap=True, **kw).render(sc)
    top = plain_renderer().legend_height
    row, col = expected_pixel(7.0, 3.0, 200, 200, top)
    far_row, far_col = expected_pixel(1.0, 9.0, 200, 200, top)
    assert tuple(off[row, col]) == BACKGROUND_COLOUR
    assert on[row, col].max() < 160  # dark at the peak
    assert tuple(on[far_row, far_col]) == BACKGROUND_COLOUR  # ~ e^-64 of the peak: white
    arena = on[top:].astype(int).sum(axis=-1)
    r_min, c_min = np.unravel_index(np.argmin(arena), arena.shape)
    assert abs(r_min + top - row) <= 10 and abs(c_min - col) <= 10  # within one grid cell


def test_heatmap_shows_components_narrower_than_a_cell() -> None:
    r = plain_renderer(show_heatmap=True, show_estimate=False)
    tr = r.transform(BOUNDS)
    # a point-like component (sigma 1 mm) placed on a cell corner, between four cell centres
    corner = tr.to_world(np.array([[100.0, 100.0]]))[0]
    est = GaussianMixture(np.ones(1), corner[None], np.eye(2)[None] * 1e-6)
    frame = r.render(scene(estimate=est))
    assert frame[100, 100].max() < 200
    # drawn by the heat map: the same scene without it leaves the pixel as it was
    bare = plain_renderer(show_heatmap=False, show_estimate=False).render(scene(estimate=est))
    assert np.any(frame[100, 100] != bare[100, 100])


def test_heatmap_sources_and_absent_mixture() -> None:
    tgt = GaussianMixture(np.ones(1), np.array([[5.0, 5.0]]), np.eye(2)[None])
    r_t = plain_renderer(show_heatmap=True, heatmap_source="targets", show_estimate=False)
    r_e = plain_renderer(show_heatmap=True, heatmap_source="estimate")
    row, col = expected_pixel(4.0, 5.0, 200, 200, r_t.legend_height)
    assert r_t.render(scene(targets=tgt))[row, col].max() < 200
    assert tuple(r_e.render(scene(targets=tgt))[row, col]) == BACKGROUND_COLOUR


def test_four_dimensional_mixtures_use_the_position_marginal() -> None:
    covs = np.eye(4)[None] * 0.3
    tgt4 = GaussianMixture(np.ones(1), np.array([[5.0, 5.0, 1.0, -1.0]]), covs)
    sc = scene(targets=tgt4)
    assert sc.targets is not None and sc.targets.dim == 2
    tgt2 = tgt4.marginal((0, 1))
    r = plain_renderer()
    np.testing.assert_array_equal(r.render(sc), r.render(scene(targets=tgt2)))


def test_legend_text_is_drawn_and_arena_not_covered() -> None:
    r = SwarmRenderer("rgb_array", 320, 320)
    frame = r.render(scene(time=1.25, divergence=0.5, caption="hello"))
    band = frame[: r.legend_height]
    assert (band.sum(axis=-1) < 200).sum() > 100  # dark text pixels
    assert r.transform(BOUNDS).offset[1] >= r.legend_height


def test_human_mode_headless() -> None:
    code = (
        "import os, numpy as np\n"
        "from rfs_swarm_env.render.renderer import Scene, SwarmRenderer\n"
        "r = SwarmRenderer('human', 160, 120, fps=1000)\n"
        "s = Scene((0, 1, 0, 1), np.array([[0.5, 0.5]]), np.array([0]), 1)\n"
        "assert r.render(s) is None and r.render(s) is None\n"
        "r.close(); r.close()\n"
        "import sys\n"
        "assert not sys.platform.startswith('linux') or os.environ['SDL_VIDEODRIVER'] == 'dummy'\n"
        "print('ok')\n"
    )
    hidden = ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")
    env = {k: v for k, v in os.environ.items() if k not in hidden}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_pygame_is_not_imported_by_the_module() -> None:
    code = (
        "import sys, rfs_swarm_env.render.renderer as r\n"
        "r.SwarmRenderer('rgb_array')\n"
        "print('pygame' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        (("rgb",), {}, "render_mode"),
        (("rgb_array", 10, 640), {}, "width"),
        (("rgb_array",), {"fps": 0}, "fps"),
        (("rgb_array",), {"heatmap_source": "truth"}, "heatmap_source"),
        (("rgb_array",), {"ellipse_sigma": 0.0}, "ellipse_sigma"),
        (("rgb_array",), {"agent_radius": 0.1}, "agent_radius"),
    ],
)
def test_renderer_rejects_bad_arguments(
    args: tuple[object, ...], kwargs: dict[str, object], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        SwarmRenderer(*args, **kwargs)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="width"):
        SwarmRenderer("rgb_array", 640.0)  # type: ignore[arg-type]


def test_legend_describes_what_is_drawn() -> None:
    est = GaussianMixture(
        np.ones(2), np.array([[3.0, 3.0], [6.0, 6.0]]), np.eye(2)[None].repeat(2, 0)
    )
    _, key = plain_renderer().legend_text(scene(estimate=est))
    assert "dashed" not in key and "solid" not in key  # small PHD rings are solid, large dashed
    assert "thin purple: PHD (mass 2.0)" in key and "thick: groups" in key


def test_heatmap_colour_map_and_scale() -> None:
    from rfs_swarm_env.render.raster import heatmap_lut
    from rfs_swarm_env.render.style import HEATMAP_COLOURS

    lut = heatmap_lut()
    assert tuple(lut[0]) == BACKGROUND_COLOUR and tuple(lut[-1]) == HEATMAP_COLOURS[-1]
    assert len({tuple(c) for c in lut}) > 200  # a colour map, not a grey ramp
    assert np.ptp(lut[128].astype(int)) > 60  # mid-scale is coloured (not grey)
    est = GaussianMixture(np.array([20.0]), np.array([[7.0, 3.0]]), np.eye(2)[None] * 0.5)
    on = SwarmRenderer("rgb_array", 640, 640, show_heatmap=True)
    off = SwarmRenderer("rgb_array", 640, 640)
    assert on.legend_height > off.legend_height  # a third legend line for the colour scale
    frame = on.render(scene(estimate=est))
    band = frame[: on.legend_height].reshape(-1, 3).astype(int)
    for level in (64, 128, 230):  # the colour bar shows the scale's colours
        assert (np.abs(band - lut[level].astype(int)).sum(axis=1) <= 12).sum() >= 3
