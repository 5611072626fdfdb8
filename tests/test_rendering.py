"""Tests of the pygame renderer (headless: SDL_VIDEODRIVER=dummy from conftest)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from formation_env.rendering import (
    BACKGROUND,
    OBSTACLE_FILL,
    UAV_INSIDE,
    UAV_OUTSIDE,
    Renderer,
    RenderFrame,
)

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

W, H = 320, 240


def rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def make_frame(
    center: tuple[float, float] = (500.0, 0.0),
    uav_offsets: np.ndarray | None = None,
    obstacles: list[np.ndarray] | None = None,
    extent: tuple[float, float, float, float] | None = None,
    horizon: int = 10,
    trail_len: int = 5,
) -> RenderFrame:
    """Ellipse a=200, b=100, theta=pi/2 (long axis vertical), UAVs in a vertical line, prediction moving +x."""
    cx, cy = center
    s = np.array([cx, cy, 20.0, 0.0, np.pi / 2, 200.0, 100.0])
    k = np.arange(1, horizon + 1)
    pred = np.tile(s, (horizon, 1))
    pred[:, 0] += 20.0 * k
    if uav_offsets is None:
        uav_offsets = np.stack([np.zeros(8), np.linspace(-150, 150, 8)], -1)
    n = len(uav_offsets)
    uavs = np.column_stack([uav_offsets + (cx, cy), np.full(n, 20.0), np.zeros(n)])
    trails = uavs[:, None, :2] - 20.0 * np.arange(trail_len, 0, -1)[None, :, None] * np.array([1.0, 0.0])
    if obstacles is None:
        obstacles = [rect(cx + 400, cx + 600, 120, 520), rect(cx + 400, cx + 600, -520, -120)]
    return RenderFrame(
        obstacles=obstacles,
        target=np.array([cx + 1500.0, cy]),
        structure=s,
        prediction=pred,
        uavs=uavs,
        trails=trails,
        step=3,
        area_ratio=0.97,
        inside=n,
        min_separation=42.0,
        extent=extent,
    )


def has_color(img: np.ndarray, color: tuple[int, int, int]) -> bool:
    return bool(np.any(np.all(img == np.array(color, np.uint8), axis=-1)))


@pytest.mark.parametrize("camera", ["follow", "overview"])
def test_rgb_array_shape_and_content(camera: str) -> None:
    r = Renderer("rgb_array", width=W, height=H, camera=camera)
    img = r.render(make_frame())
    r.close()
    assert isinstance(img, np.ndarray)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 5
    assert has_color(img, UAV_INSIDE)
    assert not has_color(img, UAV_OUTSIDE)


def test_obstacle_covers_overview_centre() -> None:
    # The formation and its prediction stay left of the obstacle, which covers the view centre.
    box = rect(-100, 100, -100, 100)
    frame = make_frame(center=(-700.0, 0.0), obstacles=[box], extent=(-1000.0, 1000.0, -1000.0, 1000.0))
    r = Renderer("rgb_array", width=W, height=H, camera="overview")
    img = r.render(frame)
    assert tuple(img[H // 2, W // 2]) == OBSTACLE_FILL
    assert tuple(img[5, W - 5]) == BACKGROUND  # a corner far from everything stays background


def test_uav_outside_drawn_in_outside_colour() -> None:
    offsets = np.array([[0.0, 0.0], [0.0, 50.0], [150.0, 0.0]])  # the last one is beyond b = 100
    r = Renderer("rgb_array", width=W, height=H)
    img = r.render(make_frame(uav_offsets=offsets))
    assert has_color(img, UAV_OUTSIDE)
    assert has_color(img, UAV_INSIDE)


def test_follow_camera_far_from_origin_shows_ellipse() -> None:
    r = Renderer("rgb_array", width=W, height=H, camera="follow")
    frame = make_frame(center=(1e5, -3e4))
    for _ in range(3):  # the smoothed scale must stay valid over frames
        img = r.render(frame)
    centre = img[H // 2 - 40 : H // 2 + 40, W // 2 - 40 : W // 2 + 40].reshape(-1, 3)
    assert np.any(np.any(centre != np.array(BACKGROUND, np.uint8), axis=-1))
    assert has_color(img, UAV_INSIDE)


def test_follow_scale_is_smoothed() -> None:
    r = Renderer("rgb_array", width=W, height=H, camera="follow")
    small = make_frame(horizon=0)
    big = make_frame(horizon=0)
    r.render(big)
    s0 = r.scale
    small.structure[5:7] = (20.0, 10.0)
    small.uavs[:, :2] = small.structure[:2]
    r.render(small)  # wants to zoom in ~10x; smoothing moves only part of the way
    assert s0 < r.scale < 5 * s0


def test_empty_parts_render() -> None:
    frame = make_frame(obstacles=[], horizon=0, trail_len=0, uav_offsets=np.zeros((1, 2)))
    frame.min_separation = float("inf")
    img = Renderer("rgb_array", width=W, height=H, camera="overview").render(frame)
    assert img.shape == (H, W, 3)


def test_human_mode_headless_and_close_twice() -> None:
    r = Renderer("human", width=W, height=H, fps=1000)
    assert r.render(make_frame()) is None
    assert r.render(make_frame()) is None
    r.close()
    r.close()


def test_human_quit_event_closes_window() -> None:
    import pygame

    r = Renderer("human", width=W, height=H, fps=1000)
    r.render(make_frame())
    pygame.event.post(pygame.event.Event(pygame.QUIT))
    assert r.render(make_frame()) is None
    assert not r.window_open
    assert r.render(make_frame()) is None  # stays closed after the user quit
    r.close()


def test_close_without_render() -> None:
    Renderer("rgb_array").close()
    Renderer("human").close()


@pytest.mark.parametrize(
    ("kwargs", "bad", "allowed"),
    [({"render_mode": "rgb"}, "'rgb'", "rgb_array"), ({"render_mode": "human", "camera": "top"}, "'top'", "overview")],
)
def test_bad_arguments_raise(kwargs: dict[str, str], bad: str, allowed: str) -> None:
    with pytest.raises(ValueError, match=bad) as err:
        Renderer(**kwargs)
    assert allowed in str(err.value)


def test_import_does_not_import_pygame() -> None:
    code = "import sys, formation_env.rendering; assert 'pygame' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
