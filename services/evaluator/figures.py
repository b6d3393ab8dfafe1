"""Top-down mission figures in the style of the paper's Fig. 4 (OpenCV only).

Each figure shows, over the 100 m x 100 m workspace (x east to the right, y north up):
Phi_c in grey scale (log scale, darker = denser, as in the paper where "dark regions ...
correspond with the true location of rocks"), the regions of interest outlined, the path so
far, the true rocks as red X with their found-radius circles (black, 5 m), and the detections
as dots, green when they found a rock and orange when false. Axis ticks are in metres.

Pure logic: `render` returns a BGR image; `write_png` stores it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

# colours (BGR)
PATH = (200, 90, 0)
ROCK = (0, 0, 220)
CIRCLE = (0, 0, 0)
FOUND = (0, 170, 0)
FALSE = (0, 140, 255)
REGION = (200, 0, 200)
TEXT = (20, 20, 20)
WHITE = (255, 255, 255)

FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass
class FigureData:
    """Everything one figure shows; positions in world metres."""

    title: str
    size_m: float = 100.0
    phi: np.ndarray | None = None  # (nx, ny), phi[ix, iy] per docs/conventions.md
    path: Sequence[tuple[float, float]] = ()
    rocks: Sequence[tuple[float, float]] = ()
    radius_m: float = 5.0
    detections: Sequence[tuple[float, float, bool]] = ()  # (x, y, found)
    regions: Sequence[tuple[float, float, float, float]] = ()  # x_min, x_max, y_min, y_max
    lines: list[str] = field(default_factory=list)  # extra text under the legend


def phi_to_grey(phi: np.ndarray) -> np.ndarray:
    """Phi_c (any positive array, ``phi[ix, iy]``) -> uint8 image, rows = y from the top.

    Log scale between the map's min and max; the densest cell is black, the emptiest white.
    """
    p = np.asarray(phi, dtype=np.float64)
    p = np.log(np.clip(p, max(float(p.max()) * 1e-12, 1e-300), None))
    lo, hi = float(p.min()), float(p.max())
    v = (p - lo) / (hi - lo) if hi > lo else np.zeros_like(p)
    grey = (255.0 * (1.0 - 0.85 * v)).astype(np.uint8)  # keep the densest cells dark grey
    return grey.T[::-1, :]


class _Frame:
    def __init__(self, px: int, size_m: float) -> None:
        self.px, self.size_m = px, size_m
        self.left, self.top, self.bottom, self.right = 64, 44, 52, 230
        self.w = self.left + px + self.right
        self.h = self.top + px + self.bottom

    def uv(self, x: float, y: float) -> tuple[int, int]:
        s = self.px / self.size_m
        return (round(self.left + x * s), round(self.top + (self.size_m - y) * s))

    def metres(self, d: float) -> int:
        return max(1, round(d * self.px / self.size_m))


def _text(
    img: np.ndarray,
    s: str,
    org: tuple[int, int],
    scale: float = 0.45,
    colour: tuple[int, int, int] = TEXT,
    thick: int = 1,
) -> None:
    cv2.putText(img, s, org, FONT, scale, colour, thick, cv2.LINE_AA)


def _x_marker(
    img: np.ndarray, c: tuple[int, int], r: int, colour: tuple[int, int, int], thick: int = 2
) -> None:
    cv2.line(img, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), colour, thick, cv2.LINE_AA)
    cv2.line(img, (c[0] - r, c[1] + r), (c[0] + r, c[1] - r), colour, thick, cv2.LINE_AA)


def render(data: FigureData, px: int = 640) -> np.ndarray:
    """Draw one figure; returns a BGR uint8 image of about ``(px + 96) x (px + 294)``.

    :param data: what to draw (world metres)
    :param px: side of the square plot area [px]
    """
    f = _Frame(px, data.size_m)
    img = np.full((f.h, f.w, 3), 255, np.uint8)
    x0, y0 = f.left, f.top
    if data.phi is not None:
        grey = cv2.resize(phi_to_grey(data.phi), (px, px), interpolation=cv2.INTER_NEAREST)
        img[y0 : y0 + px, x0 : x0 + px] = grey[:, :, None]
    else:
        img[y0 : y0 + px, x0 : x0 + px] = 235

    for xa, xb, ya, yb in data.regions:
        cv2.rectangle(img, f.uv(xa, yb), f.uv(xb, ya), REGION, 2, cv2.LINE_AA)
    for x, y in data.rocks:
        cv2.circle(img, f.uv(x, y), f.metres(data.radius_m), CIRCLE, 1, cv2.LINE_AA)
    if len(data.path) >= 2:
        pts = np.array([f.uv(x, y) for x, y in data.path], np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, PATH, 2, cv2.LINE_AA)
    if data.path:
        cv2.circle(img, f.uv(*data.path[0]), 6, WHITE, -1, cv2.LINE_AA)
        cv2.circle(img, f.uv(*data.path[0]), 6, PATH, 2, cv2.LINE_AA)
        cv2.circle(img, f.uv(*data.path[-1]), 6, PATH, -1, cv2.LINE_AA)
    for x, y in data.rocks:
        _x_marker(img, f.uv(x, y), 6, ROCK)
    for x, y, found in data.detections:
        cv2.circle(img, f.uv(x, y), 4, FOUND if found else FALSE, -1, cv2.LINE_AA)
        cv2.circle(img, f.uv(x, y), 4, TEXT, 1, cv2.LINE_AA)

    # clip what left the workspace, then frame, ticks [m], labels
    img[:y0], img[y0 + px :] = 255, 255
    img[:, :x0], img[:, x0 + px :] = 255, 255
    cv2.rectangle(img, (x0, y0), (x0 + px, y0 + px), TEXT, 1)
    step = _tick_step(data.size_m)
    for k in range(math.floor(data.size_m / step) + 1):
        m = k * step
        u, _ = f.uv(m, 0.0)
        _, v = f.uv(0.0, m)
        cv2.line(img, (u, y0 + px), (u, y0 + px + 5), TEXT, 1)
        cv2.line(img, (x0 - 5, v), (x0, v), TEXT, 1)
        label = f"{m:g}"
        (tw, th), _ = cv2.getTextSize(label, FONT, 0.4, 1)
        _text(img, label, (u - tw // 2, y0 + px + 8 + th), 0.4)
        _text(img, label, (x0 - 8 - tw, v + th // 2), 0.4)
    _text(img, "x [m]", (x0 + px // 2 - 18, y0 + px + 42), 0.45)
    _text(img, "y [m]", (4, y0 - 12), 0.45)
    _text(img, data.title, (x0, 26), 0.6, thick=1)
    _legend(img, f, data.lines)
    return img


def _tick_step(size_m: float) -> float:
    for step in (1.0, 2.0, 5.0, 10.0, 20.0, 25.0, 50.0, 100.0, 200.0, 500.0):
        if size_m / step <= 6:
            return step
    return size_m / 5.0


def _legend(img: np.ndarray, f: _Frame, lines: list[str]) -> None:
    x, y = f.left + f.px + 18, f.top + 12
    entries = [
        ("path", "line"),
        ("start / now", "start"),
        ("true rock", "x"),
        ("found radius", "circle"),
        ("detection: found", "found"),
        ("detection: false", "false"),
        ("region of interest", "region"),
        ("Phi_c (dark = dense)", "phi"),
    ]
    for k, (name, glyph) in enumerate(entries):
        cy = y + 22 * k
        c = (x + 10, cy)
        if glyph == "line":
            cv2.line(img, (x, cy), (x + 20, cy), PATH, 2, cv2.LINE_AA)
        elif glyph == "start":
            cv2.circle(img, (x + 4, cy), 5, PATH, 2, cv2.LINE_AA)
            cv2.circle(img, (x + 16, cy), 5, PATH, -1, cv2.LINE_AA)
        elif glyph == "x":
            _x_marker(img, c, 6, ROCK)
        elif glyph == "circle":
            cv2.circle(img, c, 8, CIRCLE, 1, cv2.LINE_AA)
        elif glyph in ("found", "false"):
            cv2.circle(img, c, 4, FOUND if glyph == "found" else FALSE, -1, cv2.LINE_AA)
            cv2.circle(img, c, 4, TEXT, 1, cv2.LINE_AA)
        elif glyph == "region":
            cv2.rectangle(img, (x, cy - 6), (x + 20, cy + 6), REGION, 2)
        else:
            bar = np.linspace(255, 38, 20).astype(np.uint8)
            img[cy - 5 : cy + 5, x : x + 20] = bar[None, :, None]
        _text(img, name, (x + 30, cy + 5), 0.42)
    for k, line in enumerate(lines):
        _text(img, line, (x, y + 22 * len(entries) + 18 + 20 * k), 0.42)


def side_by_side(images: Sequence[np.ndarray]) -> np.ndarray:
    """Panels next to each other (like Fig. 4's 30 / 60 / 90 min), padded to one height."""
    h = max(i.shape[0] for i in images)
    padded = [
        cv2.copyMakeBorder(i, 0, h - i.shape[0], 0, 0, cv2.BORDER_CONSTANT, value=WHITE)
        for i in images
    ]
    return cv2.hconcat(padded)


def write_png(path: str | Path, img: np.ndarray) -> Path:
    """Write ``img`` as PNG (directories created); raises OSError if OpenCV cannot."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path
