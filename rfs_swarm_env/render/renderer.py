"""Frames of the swarm: agents, targets, the observer's PHD estimate and the group statistics.

The renderer is a thin layer over numpy: every primitive (agent dots, ellipse outlines, target
crosses, the intensity heat map) is rasterised by vectorised pixel writes into a padded canvas of
packed ``0xRRGGBB`` pixels, with no Python loop over agents or components. pygame-ce only renders
the legend text, upscales the heat map (bilinear) and drives the ``"human"`` window; it is
imported lazily (the first time a :class:`SwarmRenderer` draws), never when this module is
imported, and a ``"human"`` window on a machine without a display uses SDL's dummy driver.

What a frame shows (drawn in this order):

* the arena ``Scene.bounds`` on a white background below a two-line legend band, with a light
  1-2-5 grid and a grey letterbox outside the arena (aspect ratio kept, y pointing up);
* optionally the intensity as a heat map (a sequential colour map, :data:`HEATMAP_COLOURS`:
  white at zero through yellow, orange, red and purple to dark violet at the frame's peak; the
  intensity smoothed at the heat-map resolution, evaluated by :func:`grid_intensity`), with a
  colour scale from 0 to the peak in agents/m^2 on a third legend line;
* the target formation's covariance ellipses (black, ``ellipse_sigma``-sigma);
* the group statistics the commander sees as ellipses in the group's colour (component ``k`` of
  ``Scene.groups`` is group ``k``; weight-zero groups are skipped);
* the observer's PHD components as dark purple ellipses (dashed when longer than 48 px) whose
  opacity ``0.15 + 0.85 min(w, 1)`` grows with the component weight ``w``;
* the agents as dots coloured by group (Okabe-Ito palette, colour-blind safe; grey for
  unassigned agents), with a dark rim so that they stay visible on the heat map;
* the targets' means as black crosses;
* the legend: time, number of agents, groups, divergence, caption; and a key to the symbols
  (black: targets, thick rings: groups, thin purple rings: PHD components).

Points outside the frame (agents that left the arena, far or huge ellipses, even ``1e308``) are
clipped, never an error. :func:`write_video` and the streaming :class:`VideoWriter` encode frames
to mp4 with imageio-ffmpeg (the ``video`` extra).
"""

from __future__ import annotations

import math
import os
import sys
from types import ModuleType
from typing import Any, ClassVar

import numpy as np

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.render.raster import (
    HEATMAP_CELL,
    MASKS,
    Canvas,
    cross_offsets,
    disc_offsets,
    ellipse_outlines,
    grid_intensity,
    heatmap_lut,
    nice_step,
    pack,
    unpack,
)
from rfs_swarm_env.render.scene import Scene, ScreenTransform
from rfs_swarm_env.render.style import (
    BACKGROUND_COLOUR,
    ESTIMATE_COLOUR,
    GRID_COLOUR,
    GROUP_PALETTE,
    OUTSIDE_COLOUR,
    RIM_COLOUR,
    TARGET_COLOUR,
    UNASSIGNED_COLOUR,
)

__all__ = ["RENDER_MODES", "SceneRendering", "SwarmRenderer"]

RENDER_MODES: tuple[str, ...] = ("human", "rgb_array")

_ENV_HEADLESS = "SDL_VIDEODRIVER"


def _import_pygame(headless_display: bool) -> ModuleType:
    """Import pygame-ce lazily; on a machine without a display use SDL's dummy video driver."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    if (
        headless_display
        and sys.platform.startswith("linux")
        and not os.environ.get("DISPLAY")
        and not os.environ.get("WAYLAND_DISPLAY")
    ):
        os.environ.setdefault(_ENV_HEADLESS, "dummy")
    try:
        import pygame
    except ImportError as exc:  # pragma: no cover - pygame-ce is a core dependency
        raise ImportError(
            "rendering needs pygame-ce (`pip install pygame-ce`; not the `pygame` package)"
        ) from exc
    return pygame


class SwarmRenderer:
    """Draw :class:`Scene` objects as RGB frames or in a window.

    Parameters
    ----------
    render_mode : {"rgb_array", "human"}
        ``"rgb_array"``: :meth:`render` returns an ``(H, W, 3)`` uint8 frame (no window, no
        display needed). ``"human"``: draws into a pygame window at ``fps`` and returns None;
        without a display (``DISPLAY``/``WAYLAND_DISPLAY`` unset on Linux) SDL's ``dummy`` video
        driver is used, so it runs headless too. pygame has one window per process.
    width, height : int
        Frame size in pixels (>= 64 each).
    fps : int
        Frame rate of the ``"human"`` window (and the ``render_fps`` of videos), > 0.
    show_heatmap : bool
        Draw the intensity (see ``heatmap_source``) as a heat map, evaluated by
        :func:`grid_intensity` at the centres of ``10 x 10`` px cells and bilinearly upscaled;
        the intensity is smoothed by ``N(0, (h/2)^2 I)`` (``h`` the cell size in m, so that
        components narrower than a cell still show) and normalised to its peak in the frame
        (the legend states the peak in agents/m^2).
    show_estimate : bool
        Draw the observer's PHD components (``Scene.estimate``).
    heatmap_source : {"auto", "estimate", "groups", "targets"}
        Which intensity the heat map shows; ``"auto"``: the estimate if the scene has one, else
        the groups. Nothing is drawn when the chosen mixture is absent.
    ellipse_sigma : float
        Ellipses are drawn at this many standard deviations (1 or 2 are usual), > 0.
    agent_radius : float
        Radius of the agent dots in px, >= 0.5.
    show_grid : bool
        Light 1-2-5 grid in world units (spacing in the legend).

    Raises
    ------
    ValueError, TypeError
        Naming the offending argument.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(RENDER_MODES)}

    def __init__(
        self,
        render_mode: str,
        width: int = 640,
        height: int = 640,
        *,
        fps: int = 30,
        show_heatmap: bool = False,
        show_estimate: bool = True,
        heatmap_source: str = "auto",
        ellipse_sigma: float = 2.0,
        agent_radius: float = 3.0,
        show_grid: bool = True,
    ) -> None:
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
        for name, val in (("width", width), ("height", height), ("fps", fps)):
            if isinstance(val, bool) or not isinstance(val, int | np.integer):
                raise TypeError(f"{name} must be an int, got {type(val).__name__}")
        if width < 64 or height < 64:
            raise ValueError(f"width and height must be >= 64 px, got {width} x {height}")
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if heatmap_source not in ("auto", "estimate", "groups", "targets"):
            raise ValueError(
                "heatmap_source must be 'auto', 'estimate', 'groups' or 'targets', "
                f"got {heatmap_source!r}"
            )
        if not (math.isfinite(ellipse_sigma) and ellipse_sigma > 0):
            raise ValueError(f"ellipse_sigma must be positive, got {ellipse_sigma}")
        if not (math.isfinite(agent_radius) and agent_radius >= 0.5):
            raise ValueError(f"agent_radius must be >= 0.5 px, got {agent_radius}")
        self.render_mode = render_mode
        self.width = int(width)
        self.height = int(height)
        self.fps = int(fps)
        self.show_heatmap = bool(show_heatmap)
        self.show_estimate = bool(show_estimate)
        self.heatmap_source = heatmap_source
        self.ellipse_sigma = float(ellipse_sigma)
        self.agent_radius = float(agent_radius)
        self.show_grid = bool(show_grid)
        self._dot = disc_offsets(self.agent_radius)
        rim = disc_offsets(self.agent_radius + 1.0)
        inner = np.sum(rim**2, axis=1) <= self.agent_radius**2 + 1e-9
        self._rim = rim[~inner]  # the annulus only: the dot is drawn over the rest
        arm = max(3, round(1.7 * self.agent_radius))
        self._cross = cross_offsets(arm, 2)
        self._thick = np.array([[0, 0], [1, 0], [0, 1]])
        self._thin = np.array([[0, 0], [1, 0]])
        self._packed_lut = pack(heatmap_lut())
        self._packed_palette = pack(GROUP_PALETTE)
        self._canvas = Canvas(self.width, self.height)
        self._heat_peak = 0.0
        self._font_size = max(16, self.height // 30)
        self._line_pitch = int(0.8 * self._font_size) + 1  # px (pygame's default font)
        # px band above the arena: 2 text lines, a third for the heat map's colour scale
        self.legend_height = (3 if self.show_heatmap else 2) * self._line_pitch + 6
        self._pygame: ModuleType | None = None
        self._font: Any = None
        self._surface: Any = None
        self._window: Any = None
        self._clock: Any = None

    # ------------------------------------------------------------------ pygame state
    def _ensure_pygame(self) -> ModuleType:
        if self._pygame is None:
            pg = _import_pygame(headless_display=self.render_mode == "human")
            pg.font.init()
            self._pygame = pg
            self._font = pg.font.Font(None, self._font_size)
            self._surface = pg.Surface((self.width, self.height), 0, 32, masks=MASKS)
        return self._pygame

    def _ensure_window(self) -> None:
        pg = self._ensure_pygame()
        if self._window is None:
            pg.display.init()
            pg.display.set_caption("rfs_swarm_env")
            self._window = pg.display.set_mode((self.width, self.height))
            self._clock = pg.time.Clock()

    # ------------------------------------------------------------------ drawing
    def render(self, scene: Scene) -> np.ndarray | None:
        """Draw one frame.

        Parameters
        ----------
        scene : Scene

        Returns
        -------
        uint8 array, shape (H, W, 3), for ``"rgb_array"``; None for ``"human"``.
        """
        if not isinstance(scene, Scene):
            raise TypeError(f"render() needs a Scene, got {type(scene).__name__}")
        pg = self._ensure_pygame()
        self._rasterise(scene)
        surf = self._surface
        pg.surfarray.blit_array(surf, self._canvas.interior)
        self._draw_legend(surf, scene)
        if self.render_mode == "human":
            self._ensure_window()
            self._window.blit(surf, (0, 0))
            for event in pg.event.get():
                if event.type == pg.QUIT:
                    self.close()
                    return None
            pg.display.flip()
            self._clock.tick(self.fps)
            return None
        packed = pg.surfarray.pixels2d(surf).T  # (H, W) view of 0xRRGGBB pixels
        frame = np.empty((self.height, self.width, 3), dtype=np.uint8)
        frame[..., 0] = packed >> 16  # assignment to uint8 keeps the low byte
        frame[..., 1] = packed >> 8
        frame[..., 2] = packed
        del packed  # release the surface lock before the next frame
        return frame

    def transform(self, bounds: tuple[float, float, float, float]) -> ScreenTransform:
        """The world-to-pixel map of a scene with these bounds (below the legend band)."""
        return ScreenTransform(tuple(bounds), self.width, self.height, self.legend_height)

    def _rasterise(self, scene: Scene) -> None:
        """Everything but the legend text, into ``self._canvas`` (packed pixels)."""
        W, H = self.width, self.height
        tr = self.transform(scene.bounds)
        cv = self._canvas
        img = cv.interior
        img[...] = pack(BACKGROUND_COLOUR)
        (c0, r0), s = tr.offset, tr.scale
        x0, x1, y0, y1 = scene.bounds
        ic0, ir0 = int(np.floor(c0)), int(np.floor(r0))
        ic1 = min(int(np.ceil(c0 + s * (x1 - x0))), W)
        ir1 = min(int(np.ceil(r0 + s * (y1 - y0))), H)

        self._heat_peak = 0.0
        if self.show_heatmap:
            self._draw_heatmap(img, scene, tr)
        if self.show_grid:
            step = nice_step(max(x1 - x0, y1 - y0))
            gx = np.arange(math.ceil(x0 / step), math.floor(x1 / step) + 1) * step
            gy = np.arange(math.ceil(y0 / step), math.floor(y1 / step) + 1) * step
            cols = np.clip(np.floor(c0 + s * (gx - x0)).astype(np.intp), 0, W - 1)
            rows = np.clip(np.floor(r0 + s * (y1 - gy)).astype(np.intp), 0, H - 1)
            grid = np.array(GRID_COLOUR, dtype=np.float32)
            for sl in (np.s_[cols, ir0:ir1], np.s_[ic0:ic1, rows]):  # vertical, horizontal lines
                img[sl] = pack(np.minimum(unpack(img[sl]), grid).astype(np.uint8))
        # letterbox outside the arena, and the arena's border
        out = pack(OUTSIDE_COLOUR)
        img[:ic0] = out
        img[ic1:] = out
        img[:, :ir0] = out
        img[:, ir1:] = out
        border = pack((120, 120, 120))
        img[ic0, ir0:ir1] = border
        img[ic1 - 1, ir0:ir1] = border
        img[ic0:ic1, ir0] = border
        img[ic0:ic1, ir1 - 1] = border

        sig = self.ellipse_sigma
        if scene.targets is not None and scene.targets.n_components:
            pts, _, _, _ = ellipse_outlines(scene.targets, tr, sig)
            cv.stamp(pts, self._thin, pack(TARGET_COLOUR))
        if scene.groups is not None and scene.groups.n_components:
            pts, owner, _, _ = ellipse_outlines(scene.groups, tr, sig)
            cv.stamp(pts, self._thick, self._packed_palette[owner % len(GROUP_PALETTE)])
        if self.show_estimate and scene.estimate is not None and scene.estimate.n_components:
            est = scene.estimate
            pts, owner, k, count = ellipse_outlines(est, tr, sig)
            # dashes of 6 px on ellipses longer than 48 px (small ones would look like noise)
            keep = (count < 48) | ((k // 6) % 2 == 0)
            alpha = 0.15 + 0.85 * np.clip(est.weights[owner[keep]], 0.0, 1.0)
            cv.stamp(pts[keep], self._thin, pack(ESTIMATE_COLOUR), alpha=alpha)
        if scene.n_agents:
            with np.errstate(over="ignore"):  # agents far away map to +-inf: skipped by stamp
                centres = tr.to_pixels(scene.agent_positions)
            g = scene.agent_groups
            colours = np.where(
                g >= 0, self._packed_palette[g % len(GROUP_PALETTE)], pack(UNASSIGNED_COLOUR)
            )
            cv.stamp(centres, self._rim, pack(RIM_COLOUR))
            cv.stamp(centres, self._dot, colours)
        if scene.targets is not None and scene.targets.n_components:
            tgt = scene.targets
            with np.errstate(over="ignore"):
                centres = tr.to_pixels(tgt.means[tgt.weights > 0])
            cv.stamp(centres, self._cross, pack(TARGET_COLOUR))

    def _heatmap_mixture(self, scene: Scene) -> GaussianMixture | None:
        src = self.heatmap_source
        if src == "auto":
            return scene.estimate if scene.estimate is not None else scene.groups
        return getattr(scene, src)

    def _draw_heatmap(self, img: np.ndarray, scene: Scene, tr: ScreenTransform) -> None:
        """Intensity at coarse cell centres (:func:`grid_intensity`), colour-mapped, upscaled.

        The grid has ``ceil(W / c) x ceil(H / c)`` cells with ``c = HEATMAP_CELL`` px; pygame's
        ``smoothscale`` interpolates it bilinearly to the frame.
        """
        mix = self._heatmap_mixture(scene)
        if mix is None or mix.n_components == 0:
            return
        live = mix.weights > 0
        if not np.any(live):
            return
        W, H = self.width, self.height
        gw, gh = -(-W // HEATMAP_CELL), -(-H // HEATMAP_CELL)
        cx = (np.arange(gw) + 0.5) * (W / gw)  # cell centres, px
        cy = (np.arange(gh) + 0.5) * (H / gh)
        xs = tr.to_world(np.stack([cx, np.zeros(gw)], axis=-1))[:, 0]
        ys = tr.to_world(np.stack([np.zeros(gh), cy], axis=-1))[:, 1]  # decreasing
        # anti-aliasing: the intensity smoothed by N(0, (h/2)^2 I), h = cell size in m, so that
        # components narrower than a cell are not missed between cell centres
        h = HEATMAP_CELL / tr.scale
        mix = GaussianMixture(
            mix.weights[live],
            mix.means[live],
            mix.covs[live] + (0.25 * h * h) * np.eye(2),
            validate=False,
        )
        try:
            dens = grid_intensity(mix, xs, ys)
        except ValueError:  # a singular covariance (validate=False input): no heat map
            return
        peak = float(np.max(dens))
        if not (peak > 0 and math.isfinite(peak)):
            return
        self._heat_peak = peak
        level = np.clip(np.rint(255.0 * dens / peak), 0, 255).astype(np.intp)
        pg = self._ensure_pygame()
        small = pg.Surface((gw, gh), 0, 32, masks=MASKS)
        pg.surfarray.blit_array(small, self._packed_lut[level])
        big = pg.transform.smoothscale(small, (W, H))
        img[...] = pg.surfarray.pixels2d(big)

    def _draw_legend(self, surf: Any, scene: Scene) -> None:
        line1, line2 = self.legend_text(scene)
        font, lh = self._font, self._line_pitch
        surf.blit(font.render(line1, True, (0, 0, 0)), (6, 3))
        surf.blit(font.render(line2, True, (70, 70, 70)), (6, 3 + lh))
        if self.show_heatmap:
            self._draw_colour_scale(surf, scene, 3 + 2 * lh)

    def legend_text(self, scene: Scene) -> tuple[str, str]:
        """The legend's two text lines: the scene's state, and the key to the symbols."""
        parts = [f"t = {scene.time:.3f} s", f"agents: {scene.n_agents}"]
        if scene.n_groups:
            parts.append(f"groups: {scene.n_groups}")
        if scene.divergence is not None:
            parts.append(f"D = {float(scene.divergence):.4g}")
        if scene.caption:
            parts.append(scene.caption)
        line1 = "   ".join(parts)
        # the key names what is drawn: colour and line weight (every ellipse is a solid ring,
        # only PHD components larger than 48 px are dashed)
        key = [f"\u00d7 black: targets ({self.ellipse_sigma:g}\u03c3)", "thick: groups"]
        if self.show_estimate and scene.estimate is not None:
            key.append(f"thin purple: PHD (mass {float(scene.estimate.mass):.1f})")
        if self.show_grid:
            x0, x1, y0, y1 = scene.bounds
            key.append(f"grid {nice_step(max(x1 - x0, y1 - y0)):g} m")
        return line1, "   ".join(key)

    def _draw_colour_scale(self, surf: Any, scene: Scene, y: int) -> None:
        """Third legend line: the heat map's source, its colour bar from 0 to the peak."""
        pg, font = self._ensure_pygame(), self._font
        mix = self._heatmap_mixture(scene)
        source = self.heatmap_source
        if source == "auto":
            source = "estimate" if scene.estimate is not None else "groups"
        label = font.render(f"heat map ({source}, agents/m\u00b2): 0", True, (70, 70, 70))
        surf.blit(label, (6, y))
        x = 6 + label.get_width() + 4
        bar_w = max(16, min(160, self.width // 4))
        bar_h = max(4, self._line_pitch - 4)
        if x + bar_w >= self.width:
            return
        columns = np.rint(np.linspace(0, 255, bar_w)).astype(np.intp)
        bar = np.repeat(self._packed_lut[columns][:, None], bar_h, axis=1)
        small = pg.Surface((bar_w, bar_h), 0, 32, masks=MASKS)
        pg.surfarray.blit_array(small, bar)
        surf.blit(small, (x, y + 2))
        pg.draw.rect(surf, (120, 120, 120), (x, y + 2, bar_w, bar_h), 1)
        peak = f"{self._heat_peak:.3g}" if mix is not None and self._heat_peak > 0 else "(none)"
        surf.blit(font.render(peak, True, (70, 70, 70)), (x + bar_w + 4, y))

    def close(self) -> None:
        """Close the window (``"human"``); safe to call more than once."""
        if self._window is not None and self._pygame is not None:
            self._pygame.display.quit()
        self._window = None
        self._clock = None


class SceneRendering:
    """Rendering of the API adapters: a :class:`SwarmRenderer` created on the first frame.

    Mixed into :class:`~rfs_swarm_env.envs.gymnasium_env.RFSSwarmEnv` and
    :class:`~rfs_swarm_env.RFSSwarmParallelEnv`, which provide ``render_mode``,
    ``metadata["render_fps"]``, ``_render_size`` (width, height in px), ``_show_heatmap`` and
    ``scene()``. The renderer (pygame surfaces, a window) is dropped when the env is pickled
    and re-created on demand.
    """

    _renderer: SwarmRenderer | None = None

    def _draw(self) -> np.ndarray | None:
        """Draw ``self.scene()``: an ``(H, W, 3)`` uint8 frame (``"rgb_array"``) or None."""
        if self._renderer is None:
            w, h = self._render_size  # type: ignore[attr-defined]
            self._renderer = SwarmRenderer(
                self.render_mode,  # type: ignore[attr-defined]
                w,
                h,
                fps=self.metadata["render_fps"],  # type: ignore[attr-defined]
                show_heatmap=self._show_heatmap,  # type: ignore[attr-defined]
            )
        return self._renderer.render(self.scene())  # type: ignore[attr-defined]

    def close(self) -> None:
        """Close the renderer (window); safe to call more than once."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # pygame surfaces do not pickle
        return state
