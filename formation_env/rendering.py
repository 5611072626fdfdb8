"""Pygame renderer for the elliptical virtual structure (Kahn et al. 2013).

Draws one :class:`RenderFrame` (obstacles, target, the ellipse and its MPC
prediction, the UAVs with their trails, a text overlay) either off-screen
(``"rgb_array"``) or into a window (``"human"``).  pygame is imported lazily,
inside the methods, as Gymnasium's classic-control environments do, so that
importing this module (and the env) does not need pygame or a display.

World coordinates are metres with y up; the screen has y down, so the camera
flips y.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .dynamics import SA, SB
from .geometry import ellipse_boundary, mahalanobis

if TYPE_CHECKING:
    from .config import FormationConfig
    from .plans import StructurePlan
    from .scenarios import Scenario

RENDER_MODES = ("human", "rgb_array")
CAMERAS = ("follow", "overview")

Color = tuple[int, int, int]
BACKGROUND: Color = (246, 247, 250)
GRID: Color = (232, 234, 240)
OBSTACLE_FILL: Color = (160, 160, 166)
OBSTACLE_EDGE: Color = (90, 90, 98)
TARGET: Color = (30, 150, 80)
ELLIPSE: Color = (40, 90, 200)
ELLIPSE_FILL: Color = (226, 234, 250)
PREDICTION: Color = (168, 190, 236)
UAV_INSIDE: Color = (25, 45, 110)
UAV_OUTSIDE: Color = (220, 40, 40)
TRAIL: Color = (150, 160, 190)
TEXT: Color = (30, 30, 40)
PANEL: tuple[int, int, int, int] = (255, 255, 255, 215)
PANEL_EDGE: Color = (205, 208, 218)

FOLLOW_MARGIN = 0.25  # fraction of the half-screen kept free around the formation
OVERVIEW_MARGIN = 0.08  # fraction of the auto extent added on each side
ZOOM_IN_RATE = 0.08  # exponential smoothing of the follow scale: zoom in slowly...
ZOOM_OUT_RATE = 0.5  # ...but out quickly, so the formation never leaves the view for long
PREDICTION_OUTLINES = 6  # about this many predicted ellipses are drawn over the horizon
UAV_SIZE_PX = 11.0  # triangle length; a fixed pixel size keeps UAVs visible at any zoom
MAX_COORD_PX = 1e5  # clamp screen coordinates: pygame rejects huge values


@dataclass
class RenderFrame:
    """Everything the renderer needs for one frame (world metres, radians)."""

    obstacles: list[np.ndarray]  # each (V, 2)
    target: np.ndarray  # (2,)
    structure: np.ndarray  # (7,) x_c, y_c, v_c, alpha_c, theta, a, b
    prediction: np.ndarray  # (H, 7) predicted structure states
    uavs: np.ndarray  # (N, 4) x, y, v, alpha
    trails: np.ndarray  # (N, K, 2) last K positions (K may be 0)
    step: int
    area_ratio: float  # area / initial area
    inside: int  # UAVs inside the ellipse
    min_separation: float  # metres
    extent: tuple[float, float, float, float] | None = None  # xmin, xmax, ymin, ymax for "overview"


def world_extent(scen: Scenario, uavs: NDArray[np.float64], margin: float) -> tuple[float, float, float, float]:
    """World box (xmin, xmax, ymin, ymax) [m] holding start, target, obstacles and UAVs, for the overview camera."""
    pts = [np.asarray([scen.start, scen.target]), uavs[:, :2], *scen.obstacles]
    p = np.concatenate(pts, 0)
    lo, hi = p.min(0) - margin, p.max(0) + margin
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))


def episode_frame(layout: Scenario, plan: StructurePlan, t: int, uavs: NDArray[np.float64],
                  inside: NDArray[np.bool_], nearest_distance: NDArray[np.float64], trails: Iterable[NDArray],
                  extent: tuple[float, float, float, float], cfg: FormationConfig) -> RenderFrame:
    """The frame of an episode at step ``t`` of its ``plan``: UAV states ``(N, 4)``, their inside flags
    and nearest distances ``(N,)``, their last positions (each ``(N, 2)``, oldest first)."""
    s = plan.states[t]
    return RenderFrame(
        obstacles=list(layout.obstacles),
        target=np.asarray(layout.target, float),
        structure=s.copy(),
        prediction=plan.predicted(min(t, plan.T - 1), cfg.HP_ell),
        uavs=np.array(uavs, float),
        trails=np.stack(list(trails), axis=1),
        step=t,
        area_ratio=float(np.pi * s[SA] * s[SB] / cfg.area0),
        inside=int(inside.sum()),
        min_separation=float(nearest_distance.min()),
        extent=extent,
    )


def _outline(s: NDArray[np.float64], n: int = 72) -> NDArray[np.float64]:
    """Boundary points (n, 2) of the ellipse of a structure state (7,)."""
    return ellipse_boundary(s[:2], s[5], s[6], s[4], n)


def _nice_length(x: float) -> float:
    """Largest 1-2-5 x 10^k value <= x, for a readable scale bar."""
    p = 10.0 ** math.floor(math.log10(x))
    return max(m * p for m in (1.0, 2.0, 5.0) if m * p <= x)


def _fmt_distance(d: float) -> str:
    return f"{d:.1f} m" if math.isfinite(d) else "-"


class Renderer:
    """Renders :class:`RenderFrame` objects with pygame.

    ``camera="follow"`` centres on the structure and zooms (smoothly) to fit the
    ellipse, its prediction and the UAVs; ``"overview"`` shows a fixed world box.
    """

    def __init__(
        self, render_mode: str, width: int = 700, height: int = 700, fps: int = 20, camera: str = "follow"
    ) -> None:
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
        self.render_mode, self.camera = render_mode, camera
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self._surface: Any = None  # off-screen canvas, drawn every frame
        self._window: Any = None  # pygame display (human mode only)
        self._clock: Any = None
        self._font: Any = None
        self._font_tried = False
        self._user_quit = False  # the window was closed by the user: stop drawing
        self._scale: float | None = None  # px per metre, smoothed (follow) or fixed (overview)
        self._extent: tuple[float, float, float, float] | None = None  # fixed overview box

    # ------------------------------------------------------------------ public

    @property
    def scale(self) -> float | None:
        """The last frame's zoom [px/m] (None before the first frame)."""
        return self._scale

    @property
    def window_open(self) -> bool:
        """Whether the human-mode window is open."""
        return self._window is not None

    def render(self, frame: RenderFrame) -> np.ndarray | None:
        """Draw ``frame``; return an (H, W, 3) uint8 image in ``"rgb_array"`` mode, else None."""
        import pygame

        if self.render_mode == "human" and not self._open_window(pygame):
            return None
        if self._surface is None:
            self._surface = pygame.Surface((self.width, self.height))
        center, scale = self._camera(frame)
        self._draw(pygame, self._surface, frame, center, scale)
        if self.render_mode == "rgb_array":
            # surfarray is (W, H, 3); images are (H, W, 3).
            return np.ascontiguousarray(np.transpose(pygame.surfarray.array3d(self._surface), (1, 0, 2)), np.uint8)
        self._window.blit(self._surface, (0, 0))
        pygame.display.flip()
        self._clock.tick(self.fps)
        return None

    def close(self) -> None:
        """Close the window (if any) and drop pygame resources; safe to call twice."""
        if self._window is not None:
            import pygame

            pygame.display.quit()
        self._window = self._surface = self._clock = None

    # ------------------------------------------------------------------ window

    def _open_window(self, pygame: Any) -> bool:
        """Create the window on first use and handle its events; False once the user closed it."""
        if self._user_quit:
            return False
        if self._window is None:
            pygame.display.init()
            pygame.display.set_caption("formation_env: elliptical virtual structure")
            self._window = pygame.display.set_mode((self.width, self.height))
            self._clock = pygame.time.Clock()
        for event in pygame.event.get():
            if event.type == pygame.QUIT:
                self._user_quit = True
                self.close()
                return False
        return True

    # ------------------------------------------------------------------ camera

    def _camera(self, frame: RenderFrame) -> tuple[NDArray[np.float64], float]:
        """World point at the screen centre and the scale [px/m] for this frame."""
        if self.camera == "overview":
            return self._overview(frame)
        return self._follow(frame)

    def _follow(self, frame: RenderFrame) -> tuple[NDArray[np.float64], float]:
        center = np.asarray(frame.structure[:2], float)
        states = [np.asarray(frame.structure, float)] + list(np.asarray(frame.prediction, float).reshape(-1, 7))
        pts = np.concatenate([_outline(s, 24) for s in states] + [np.asarray(frame.uavs, float).reshape(-1, 4)[:, :2]])
        half = np.maximum(np.max(np.abs(pts - center), axis=0), 1.0)  # world half-extent to fit [m]
        target = (1.0 - FOLLOW_MARGIN) * min(self.width / 2 / half[0], self.height / 2 / half[1])
        if self._scale is None:
            self._scale = target
        else:  # smooth in log space so zooming feels uniform at every scale
            rate = ZOOM_OUT_RATE if target < self._scale else ZOOM_IN_RATE
            self._scale = float(np.exp((1 - rate) * np.log(self._scale) + rate * np.log(target)))
        return center, self._scale

    def _overview(self, frame: RenderFrame) -> tuple[NDArray[np.float64], float]:
        if frame.extent is not None:
            box = tuple(float(v) for v in frame.extent)
        else:
            if self._extent is None:  # computed once, so the view never moves
                self._extent = self._auto_extent(frame)
            box = self._extent
        xmin, xmax, ymin, ymax = box
        scale = min(self.width / max(xmax - xmin, 1e-9), self.height / max(ymax - ymin, 1e-9))
        return np.array([(xmin + xmax) / 2, (ymin + ymax) / 2]), scale

    @staticmethod
    def _auto_extent(frame: RenderFrame) -> tuple[float, float, float, float]:
        """A box around obstacles, target, structure (with prediction) and UAVs, plus a margin."""
        states = [np.asarray(frame.structure, float)] + list(np.asarray(frame.prediction, float).reshape(-1, 7))
        pts = np.concatenate(
            [np.asarray(o, float).reshape(-1, 2) for o in frame.obstacles]
            + [np.asarray(frame.target, float).reshape(1, 2), np.asarray(frame.uavs, float).reshape(-1, 4)[:, :2]]
            + [np.asarray(frame.trails, float).reshape(-1, 2)]
            + [_outline(s, 24) for s in states]
        )
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = OVERVIEW_MARGIN * np.maximum(hi - lo, 1.0)
        return float(lo[0] - pad[0]), float(hi[0] + pad[0]), float(lo[1] - pad[1]), float(hi[1] + pad[1])

    # ------------------------------------------------------------------ drawing

    def _draw(self, pygame: Any, surf: Any, frame: RenderFrame, center: NDArray[np.float64], scale: float) -> None:
        """Paint the whole frame, back to front."""
        origin = np.array([self.width / 2, self.height / 2])

        def to_px(p: np.ndarray) -> list[tuple[float, float]]:
            q = (np.asarray(p, float).reshape(-1, 2) - center) * scale * np.array([1.0, -1.0]) + origin
            return [tuple(r) for r in np.clip(q, -MAX_COORD_PX, MAX_COORD_PX)]

        surf.fill(BACKGROUND)
        self._draw_grid(pygame, surf, center, scale)
        # Tint the ellipse under the obstacles, so any overlap reads as "obstacle".
        pygame.draw.polygon(surf, ELLIPSE_FILL, to_px(_outline(np.asarray(frame.structure, float), 120)))
        for poly in frame.obstacles:
            pts = to_px(poly)
            pygame.draw.polygon(surf, OBSTACLE_FILL, pts)
            pygame.draw.polygon(surf, OBSTACLE_EDGE, pts, 2)
        self._draw_target(pygame, surf, to_px(frame.target)[0])
        self._draw_structure(pygame, surf, frame, to_px)
        self._draw_uavs(pygame, surf, frame, to_px)
        self._draw_scale_bar(pygame, surf, scale)
        self._draw_text(pygame, surf, frame)

    def _draw_grid(self, pygame: Any, surf: Any, center: NDArray[np.float64], scale: float) -> None:
        """Faint world grid, so motion is visible even when the follow camera tracks the formation."""
        step = _nice_length(120.0 / scale)  # about one line every 60-120 px
        half = np.array([self.width, self.height]) / 2 / scale
        for axis in (0, 1):
            lo = math.ceil((center[axis] - half[axis]) / step) * step
            for w in np.arange(lo, center[axis] + half[axis], step):
                if axis == 0:
                    x = self.width / 2 + (w - center[0]) * scale
                    pygame.draw.line(surf, GRID, (x, 0), (x, self.height))
                else:
                    y = self.height / 2 - (w - center[1]) * scale
                    pygame.draw.line(surf, GRID, (0, y), (self.width, y))

    @staticmethod
    def _draw_target(pygame: Any, surf: Any, p: tuple[float, float]) -> None:
        x, y = p
        pygame.draw.circle(surf, TARGET, (x, y), 9, 2)
        pygame.draw.line(surf, TARGET, (x - 13, y), (x + 13, y), 2)
        pygame.draw.line(surf, TARGET, (x, y - 13), (x, y + 13), 2)

    @staticmethod
    def _draw_structure(pygame: Any, surf: Any, frame: RenderFrame, to_px: Any) -> None:
        """Predicted ellipses faintly (a few over the horizon, last one included), then the current one."""
        pred = np.asarray(frame.prediction, float).reshape(-1, 7)
        if len(pred):
            every = max(1, len(pred) // PREDICTION_OUTLINES)
            for s in pred[::-1][::every]:  # the horizon end always drawn
                pygame.draw.aalines(surf, PREDICTION, True, to_px(_outline(s)))
            pygame.draw.aalines(surf, PREDICTION, False, to_px(np.vstack([frame.structure[:2], pred[:, :2]])))
        s = np.asarray(frame.structure, float)
        pygame.draw.lines(surf, ELLIPSE, True, to_px(_outline(s, 120)), 3)
        pygame.draw.circle(surf, ELLIPSE, to_px(s[:2])[0], 3)

    @staticmethod
    def _draw_uavs(pygame: Any, surf: Any, frame: RenderFrame, to_px: Any) -> None:
        """Trails, then oriented triangles; red when outside the ellipse (Mahalanobis distance > 1)."""
        uavs = np.asarray(frame.uavs, float).reshape(-1, 4)
        trails = np.asarray(frame.trails, float)
        for tr in trails if trails.ndim == 3 else []:
            if len(tr) >= 2:
                pygame.draw.aalines(surf, TRAIL, False, to_px(tr))
        s = np.asarray(frame.structure, float)
        inside = mahalanobis(uavs[:, :2], s[:2], s[5], s[6], s[4]) <= 1.0
        for (x, y), alpha, ok in zip(to_px(uavs[:, :2]), uavs[:, 3], inside, strict=True):
            c, sn = math.cos(alpha), -math.sin(alpha)  # screen y is down
            L = UAV_SIZE_PX
            tip = (x + L * c, y + L * sn)
            left = (x - 0.5 * L * c - 0.5 * L * sn, y - 0.5 * L * sn + 0.5 * L * c)
            right = (x - 0.5 * L * c + 0.5 * L * sn, y - 0.5 * L * sn - 0.5 * L * c)
            pygame.draw.polygon(surf, UAV_INSIDE if ok else UAV_OUTSIDE, [tip, left, right])

    def _draw_scale_bar(self, pygame: Any, surf: Any, scale: float) -> None:
        length = _nice_length(0.2 * self.width / scale)
        x1, y = self.width - 16, self.height - 16
        x0 = x1 - length * scale
        pygame.draw.line(surf, TEXT, (x0, y), (x1, y), 2)
        for x in (x0, x1):
            pygame.draw.line(surf, TEXT, (x, y - 5), (x, y + 1), 2)
        self._blit_lines(pygame, surf, [f"{length:g} m"], (x0, y - 22), panel=False)

    def _draw_text(self, pygame: Any, surf: Any, frame: RenderFrame) -> None:
        n = len(np.asarray(frame.uavs).reshape(-1, 4))
        lines = [
            f"step {frame.step}",
            f"area {100 * frame.area_ratio:.0f}% of initial",
            f"inside {frame.inside}/{n}",
            f"min sep {_fmt_distance(frame.min_separation)}",
        ]
        self._blit_lines(pygame, surf, lines, (10, 10), panel=True)

    # ------------------------------------------------------------------ text

    def _get_font(self, pygame: Any) -> Any:
        """pygame's bundled font, or None when the font module is unavailable (text is then skipped)."""
        if not self._font_tried:
            self._font_tried = True
            try:
                pygame.font.init()
                self._font = pygame.font.Font(None, 20)
            except Exception:  # pygame built without SDL_ttf, missing font file, ...
                self._font = None
        return self._font

    def _blit_lines(self, pygame: Any, surf: Any, lines: list[str], pos: tuple[float, float], panel: bool) -> None:
        font = self._get_font(pygame)
        if font is None:
            return
        images = [font.render(t, True, TEXT) for t in lines]
        x, y = pos
        if panel:  # translucent box keeps text readable over obstacles
            w = max(im.get_width() for im in images) + 12
            h = sum(im.get_height() + 2 for im in images) + 8
            box = pygame.Surface((w, h), pygame.SRCALPHA)
            box.fill(PANEL)
            surf.blit(box, (x - 6, y - 4))
            pygame.draw.rect(surf, PANEL_EDGE, (x - 6, y - 4, w, h), 1)
        for im in images:
            surf.blit(im, (x, y))
            y += im.get_height() + 2
