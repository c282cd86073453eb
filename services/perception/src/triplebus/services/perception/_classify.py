"""Colour (HSV) and shape (top-face outline) classification, and yaw modulo symmetry."""

from __future__ import annotations

import math
from typing import Final

import cv2
import numpy as np
import numpy.typing as npt

__all__ = [
    "COLORS",
    "SHAPES",
    "SYMMETRY",
    "ShapeFit",
    "classify_color",
    "fit_shape",
    "wrap_angle",
]

COLORS: Final = ("red", "green", "blue", "yellow", "white", "black", "gray")
"""Colour names perception reports (besides "unknown"). Gray is the look-alike blocks of the
partially observable scene."""

SHAPES: Final = ("square", "triangle", "circle", "hexagon")
"""Top-face shapes of blocks (besides "unknown"); mugs have the shape "mug"."""

SYMMETRY: Final[dict[str, float]] = {
    "square": math.pi / 2,
    "triangle": 2 * math.pi / 3,
    "hexagon": math.pi / 3,
    "circle": 0.0,  # yaw undefined
    "mug": 2 * math.pi,  # the handle breaks every symmetry
}
"""Rotational symmetry period of each shape (0: every yaw looks the same)."""

# Hue bands on OpenCV's 0..180 scale; gaps between them (orange, cyan, purple) are "unknown".
_HUE_BANDS: Final = (
    ("red", 0.0, 9.0),
    ("yellow", 20.0, 35.0),
    ("green", 40.0, 85.0),
    ("blue", 95.0, 130.0),
    ("red", 165.0, 180.0),
)
_S_GRAY = 60  # saturation (0..255) below which a pixel is achromatic
_V_BLACK = 60
_V_WHITE = 185

# Features of each ideal top face: fill ratio (area over its minimum enclosing circle's) and the
# 3-, 4- and 6-fold angular harmonics of the outline radius. The harmonics separate hexagon from
# circle (0.089 vs 0) far better than the fill ratio, which pixel jaggies bias low.
_IDEAL: Final = {
    "triangle": (3 * math.sqrt(3) / (4 * math.pi), 0.4214, 0.0, 0.2217),
    "square": (2 / math.pi, 0.0, 0.2146, 0.0),
    "hexagon": (3 * math.sqrt(3) / (2 * math.pi), 0.0, 0.0, 0.0885),
    "circle": (1.0, 0.0, 0.0, 0.0),
}
# Feature spreads (fill, harmonics) for a perfectly resolved outline, and how fast they grow
# with the pixel size relative to the face (coarse pixels round the corners off, pulling every
# shape toward a circle and the fill ratio of circles down).
_SIGMA_BASE: Final = np.array([0.04, 0.015, 0.015, 0.012])
_SIGMA_PER_PIXEL: Final = np.array([2.0, 0.9, 0.9, 0.6])
_UNKNOWN_DISTANCE = 30.0  # squared normalised distance beyond which no shape fits
_VERTICES: Final = {"triangle": 3, "square": 4, "hexagon": 6}
# Angle of a vertex from the shape's local x axis at yaw 0 (the sim's meshes: triangle and
# hexagon have a vertex on +y, the cube's corners sit at 45 degrees).
_VERTEX_OFFSET: Final = {"triangle": math.pi / 2, "square": math.pi / 4, "hexagon": math.pi / 2}


def wrap_angle(a: float, period: float = 2 * math.pi) -> float:
    """`a` folded into [-period/2, period/2); a period of 0 gives 0 (undefined yaw)."""
    if period <= 0:
        return 0.0
    return (a + period / 2) % period - period / 2


def _pixel_color(h: npt.NDArray[np.float64], s: npt.NDArray[np.float64],
                 v: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:  # fmt: skip
    """Index into COLORS (len(COLORS) = unknown) of every pixel."""
    unknown = len(COLORS)
    out = np.full(h.shape, unknown, dtype=np.int64)
    chromatic = (s >= _S_GRAY) & (v >= _V_BLACK)
    for name, lo, hi in _HUE_BANDS:
        out[chromatic & (h >= lo) & (h < hi)] = COLORS.index(name)
    achro = ~chromatic
    out[achro & (v < _V_BLACK)] = COLORS.index("black")
    out[achro & (v >= _V_WHITE)] = COLORS.index("white")
    out[achro & (v >= _V_BLACK) & (v < _V_WHITE)] = COLORS.index("gray")
    return out


def classify_color(rgb_pixels: npt.NDArray[np.uint8]) -> tuple[str, float]:
    """Colour name of a set of pixels (N x 3 rgb8) by majority vote in HSV.

    Returns:
        (name, confidence): the winning colour (or "unknown" when no colour band holds a
        majority) and the fraction of pixels that voted for it.
    """
    if len(rgb_pixels) == 0:
        return "unknown", 0.0
    hsv = cv2.cvtColor(rgb_pixels.reshape(-1, 1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3)
    votes = _pixel_color(*(hsv[:, i].astype(np.float64) for i in range(3)))
    counts = np.bincount(votes, minlength=len(COLORS) + 1)
    best = int(np.argmax(counts))
    frac = float(counts[best]) / len(votes)
    if best == len(COLORS) or frac < 0.5:
        return "unknown", frac if best == len(COLORS) else 1.0 - frac
    return COLORS[best], frac


class ShapeFit:
    """A top-face outline's shape, yaw (modulo symmetry), centroid, size and confidence."""

    __slots__ = ("centroid", "confidence", "features", "fill", "shape", "size", "yaw")

    def __init__(self, shape: str, confidence: float, yaw: float, centroid: tuple[float, float],
                 size: float, fill: float, features: npt.NDArray[np.float64]) -> None:  # fmt: skip
        self.shape, self.confidence, self.yaw = shape, confidence, yaw
        self.centroid, self.size, self.fill, self.features = centroid, size, fill, features


def _harmonic(poly: npt.NDArray[np.float64], c: npt.NDArray[np.float64], n: int) -> complex:
    """n-th angular Fourier coefficient of the outline radius, weighted by arc length and
    normalised by the mean radius: its magnitude says how n-fold the outline is, its angle
    where the vertices point. Every boundary point votes, so it is steady under pixel noise."""
    seg = np.roll(poly, -1, axis=0) - poly
    mid = poly + seg / 2 - c
    w = np.hypot(seg[:, 0], seg[:, 1])
    r = np.hypot(mid[:, 0], mid[:, 1])
    th = np.arctan2(mid[:, 1], mid[:, 0])
    return complex(np.sum(w * r * np.exp(1j * n * th)) / np.sum(w * r))


def fit_shape(
    poly: npt.NDArray[np.float64], edge_offset: float = 0.0, pixel_size: float = 0.0
) -> ShapeFit | None:
    """Classify a closed top-face outline given in world metres (N x 2, N >= 8).

    `edge_offset` (m) is how far the true edge lies outside the outline (a traced contour
    runs through boundary pixel centres); area and enclosing radius are corrected by it.
    `pixel_size` (m on the face) widens the feature tolerances for coarsely sampled faces.

    Features: fill ratio and the 3-, 4-, 6-fold radial harmonics, compared with each ideal
    shape's; the nearest wins, and its share of the likelihood is the confidence. Yaw comes
    from the phase of the shape's own harmonic. Returns None for outlines too small or
    degenerate to measure.
    """
    if len(poly) < 8:
        return None
    mm = (poly * 1000.0).astype(np.float32).reshape(-1, 1, 2)
    m = cv2.moments(mm)
    area = m["m00"]
    if area <= 1.0:  # below 1 mm^2
        return None
    c = np.array([m["m10"] / area, m["m01"] / area])
    (_, _), radius = cv2.minEnclosingCircle(mm)
    delta = edge_offset * 1000.0
    # Growing a convex outline by delta adds perimeter x delta + pi delta^2 to its area.
    area += cv2.arcLength(mm, True) * delta + math.pi * delta * delta
    radius += delta
    fill = area / (math.pi * radius * radius)
    pts = mm.reshape(-1, 2).astype(np.float64)
    h = {n: _harmonic(pts, c, n) for n in (3, 4, 6)}
    feat = np.array([fill, abs(h[3]), abs(h[4]), abs(h[6])])
    rel = pixel_size * 1000.0 / max(2.0 * radius, 1e-6)
    sigma = _SIGMA_BASE + _SIGMA_PER_PIXEL * rel
    dist = {s: float(np.sum(((feat - np.array(f)) / sigma) ** 2)) for s, f in _IDEAL.items()}
    shape = min(dist, key=dist.__getitem__)
    best = dist[shape]
    like = {s: math.exp(-(d - best) / 2) for s, d in dist.items()}
    confidence = 1.0 / sum(like.values())
    if best > _UNKNOWN_DISTANCE:
        shape, confidence = "unknown", 0.3
    yaw = 0.0
    if shape in _VERTEX_OFFSET:
        n = _VERTICES[shape]
        direction = float(np.angle(h[n])) / n
        yaw = wrap_angle(direction - _VERTEX_OFFSET[shape], SYMMETRY[shape])
    # Size in the scene's convention: 2 x circumradius (triangle, hexagon), diameter (circle),
    # side (square), from the area so that jagged edges average out.
    k = {"triangle": 3 * math.sqrt(3) / 4, "hexagon": 3 * math.sqrt(3) / 2, "circle": math.pi}
    size = math.sqrt(area) if shape in ("square", "unknown") else 2 * math.sqrt(area / k[shape])
    return ShapeFit(shape, confidence, yaw, (c[0] / 1000, c[1] / 1000), size / 1000, fill, feat)
