"""A tiny numpy ray caster of coloured prisms on a table, for tests that need no simulator.

Objects are vertical prisms over a regular polygon (a circle is a 48-gon) standing on the
table plane; each pixel's ray is intersected with the table and every prism's top and sides.
Tops are drawn in the object's colour, sides darker (so edges look as they do in a render).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from triplebus.schemas import CameraInfo
from triplebus.services.perception._geometry import Offset, world_from_camera
from triplebus.services.perception._perceive import PerceptionParams

__all__ = ["SyntheticObject", "overhead_camera", "render_synthetic"]

_SIDES = {"triangle": 3, "square": 4, "hexagon": 6, "circle": 48}
# Vertex angle at yaw 0, matching the sim's meshes (see `_classify._VERTEX_OFFSET`).
_FIRST_VERTEX = {"triangle": math.pi / 2, "square": math.pi / 4, "hexagon": math.pi / 2,
                 "circle": 0.0}  # fmt: skip


@dataclass(frozen=True, slots=True)
class SyntheticObject:
    """A prism: `shape` in square/triangle/circle/hexagon, centre (x, y) on the table, `size`
    as the scene gives it (side, or 2 x circumradius), `height`, rgb in 0..255, `base` the
    height above the table it stands on (a stack)."""

    shape: str
    x: float
    y: float
    yaw: float = 0.0
    rgb: tuple[int, int, int] = (220, 30, 30)
    size: float = 0.04
    height: float = 0.04
    base: float = 0.0

    def polygon(self) -> npt.NDArray[np.float64]:
        """World (x, y) vertices, counter-clockwise."""
        n = _SIDES[self.shape]
        r = self.size / 2 * (math.sqrt(2) if self.shape == "square" else 1.0)
        a = _FIRST_VERTEX[self.shape] + self.yaw + 2 * math.pi * np.arange(n) / n
        return np.column_stack([self.x + r * np.cos(a), self.y + r * np.sin(a)])


def overhead_camera(
    width: int = 320,
    height: int = 240,
    eye: tuple[float, float, float] = (0.62, 0.0, 1.25),
    target: tuple[float, float, float] = (0.56, 0.0, 0.421),
    fov_deg: float = 45.0,
) -> CameraInfo:
    """A pinhole camera at `eye` looking at `target`, image up = world +x (as the sim's)."""
    e, t = np.array(eye, dtype=float), np.array(target, dtype=float)
    z = (t - e) / np.linalg.norm(t - e)  # optical axis
    up = np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)  # image right; with up = +x and z ~ -z_world this is world -y
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image down
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, e
    f = (height / 2) / math.tan(math.radians(fov_deg) / 2)
    return CameraInfo(
        width=width, height=height, fx=f, fy=f, cx=width / 2, cy=height / 2,
        world_from_camera=[float(v) for v in m.reshape(-1)], near=0.01, far=5.0,
    )  # fmt: skip


def render_synthetic(
    objects: Sequence[SyntheticObject],
    camera: CameraInfo,
    *,
    table_z: float = 0.421,
    table_rgb: tuple[int, int, int] = (184, 148, 107),
    pixel_offset: Offset | None = None,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
    """Render rgb (HxWx3 uint8) and depth (HxW float32, metres along the optical axis).

    Pixel rays pass where `pixel_offset` says (default: `PerceptionParams`'), so frames
    look to perception exactly as the sim's camera's do.
    """
    off = PerceptionParams().pixel_offset if pixel_offset is None else pixel_offset
    t = world_from_camera(camera)
    w, h = camera.width, camera.height
    u, v = np.meshgrid(np.arange(w) + off[0], np.arange(h) + off[1])
    ray_c = np.stack(
        [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1
    )
    d = ray_c @ t[:3, :3].T  # world direction; its optical-axis component is 1
    o = t[:3, 3]
    best = np.full((h, w), np.inf)
    rgb = np.zeros((h, w, 3), dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_table = (table_z - o[2]) / d[..., 2]
    hit = s_table > 0
    best[hit] = s_table[hit]
    rgb[hit] = table_rgb
    for obj in objects:
        poly = obj.polygon()
        z0, z1 = table_z + obj.base, table_z + obj.base + obj.height
        colour = np.array(obj.rgb, dtype=np.float64)
        # Top face: the ray meets z = z1 inside the convex polygon.
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z1 - o[2]) / d[..., 2]
        px, py = o[0] + s * d[..., 0], o[1] + s * d[..., 1]
        inside = s > 0
        n = len(poly)
        for i in range(n):
            (ax, ay), (bx, by) = poly[i], poly[(i + 1) % n]
            inside &= (bx - ax) * (py - ay) - (by - ay) * (px - ax) >= 0
        take = inside & (s < best)
        best[take], rgb[take] = s[take], colour
        # Sides: vertical quads over each edge, shaded by how much they face the light (+z, +x).
        for i in range(n):
            (ax, ay), (bx, by) = poly[i], poly[(i + 1) % n]
            ex, ey = bx - ax, by - ay
            den = d[..., 0] * ey - d[..., 1] * ex
            with np.errstate(divide="ignore", invalid="ignore"):
                s = ((ax - o[0]) * ey - (ay - o[1]) * ex) / den
                q = ((ax - o[0]) * d[..., 1] - (ay - o[1]) * d[..., 0]) / den
            z = o[2] + s * d[..., 2]
            ok = (s > 0) & (q >= 0) & (q <= 1) & (z >= z0) & (z <= z1) & (s < best)
            nx, ny = ey / math.hypot(ex, ey), -ex / math.hypot(ex, ey)
            shade = 0.55 + 0.2 * max(nx, 0.0) + 0.1 * abs(ny)
            best[ok], rgb[ok] = s[ok], colour * shade
    depth = np.where(np.isfinite(best), best, camera.far).astype(np.float32)  # s = optical depth
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8), depth
