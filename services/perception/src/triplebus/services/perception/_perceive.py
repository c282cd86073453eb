"""The perception pipeline: RGB-D frame -> objects on the table.

1. Back-project depth to world points; height above the table top.
2. Foreground = valid pixels between `min_height` and `occluder_height` above the table
   (anything taller, e.g. the arm at home, is an occluder); connected components.
3. A component that is tall, wide and ring-topped is a mug; otherwise its flat height levels
   are block top faces (a stack shows one face per visible level).
4. Each top face's outline is traced at sub-pixel precision (upsampled mask) and its rays are
   intersected with the face's own world plane, so shape, size, yaw and centre are measured
   without perspective distortion.
5. Colour by HSV vote over the face; names per the LDIP conventions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import msgspec
import numpy as np
import numpy.typing as npt
from triplebus.schemas import CameraInfo, Header, ObjectObservation, SceneObservation
from triplebus.services.perception._classify import (
    SYMMETRY,
    classify_color,
    fit_shape,
    wrap_angle,
)
from triplebus.services.perception._errors import FrameError
from triplebus.services.perception._frames import validate_camera
from triplebus.services.perception._geometry import WorldMaps, backproject, pixels_to_plane

__all__ = ["Detection", "Perception", "PerceptionParams", "perceive"]

Mask = npt.NDArray[np.bool_]
F64 = npt.NDArray[np.float64]

_UPSAMPLE = 4  # outline tracing resolution, sub-pixels per pixel
_MUG_YAW_OFFSET = math.pi / 2  # the pybullet mug's handle points along its local +y


class PerceptionParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Tunable thresholds (metres unless named otherwise); defaults fit the LDIP scene."""

    table_z: float = 0.421
    min_height: float = 0.006
    """Pixels lower than this above the table are table."""
    occluder_height: float = 0.13
    """Pixels higher than this are not objects but occluders (the arm)."""
    level_tolerance: float = 0.0025
    """Half-width of the height band that makes up one flat top face."""
    min_face_area: float = 1.2e-4
    """Smallest top face taken as an object (m^2): the LDIP triangle's face is 5.2e-4."""
    block_height: float = 0.04
    """Height of one LDIP block: a taller face hints at a stack with hidden lower blocks."""
    mug_min_height: float = 0.06
    mug_min_radius: float = 0.03
    pixel_offset: tuple[float, float] = (0.0, 1.0)
    """Where a pixel's ray really passes, relative to its index, in OpenCV's convention (px).
    Measured for the triplebus sim's pybullet TinyRenderer camera, whose `CameraInfo` says
    (cx, cy) = (W/2, H/2) but whose rows sample one pixel lower; (0, 0) for OpenCV cameras."""
    workspace: tuple[float, float, float, float] = (0.15, 1.05, -0.6, 0.6)
    """World (x_min, x_max, y_min, y_max): objects outside are ignored (robot base, floor)."""


@dataclass(frozen=True, slots=True)
class Detection:
    """One perceived object with what it looked like in the image (for drawing and audit)."""

    observation: ObjectObservation
    outline_px: npt.NDArray[np.float32]
    """Image-space outline (N x 2, array-index pixel coordinates) of the measured face."""
    occluded: bool = False
    notes: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Perception:
    """The result of `perceive`: a scene description plus per-object image evidence."""

    scene: str
    detections: list[Detection]
    confidence: float
    notes: list[str] = field(default_factory=list)
    frame_id: str = ""

    @property
    def objects(self) -> list[ObjectObservation]:
        """The perceived objects, in naming order."""
        return [d.observation for d in self.detections]

    def to_observation(self, header: Header) -> SceneObservation:
        """The `SceneObservation(source="perception")` the roles read."""
        return SceneObservation(
            header=header,
            scene=self.scene,
            source="perception",
            objects=self.objects,
            frame_id=self.frame_id,
            confidence=self.confidence,
            notes=list(self.notes),
        )


@dataclass(slots=True)
class _Raw:
    """A detection before naming."""

    kind: str
    color: str
    shape: str
    position: tuple[float, float, float]
    yaw: float
    size: tuple[float, float, float]
    confidence: float
    outline_px: npt.NDArray[np.float32]
    occluded: bool
    notes: list[str]


def _pixel_area(depth: npt.NDArray[np.float32], camera: CameraInfo) -> F64:
    """World area (m^2) a pixel covers on a plane facing the camera."""
    d = np.nan_to_num(depth.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return d * d / (camera.fx * camera.fy)


def _trace(mask: Mask) -> npt.NDArray[np.float64] | None:
    """Sub-pixel outline (N x 2, array-index coordinates) of the largest blob of a mask.

    The mask is upsampled with bilinear interpolation and cut at 0.5, which puts the edge
    halfway between inside and outside pixel centres: the unbiased edge of a coverage mask.
    """
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    x0, y0 = max(int(xs.min()) - 2, 0), max(int(ys.min()) - 2, 0)
    x1, y1 = int(xs.max()) + 3, int(ys.max()) + 3
    crop = mask[y0:y1, x0:x1].astype(np.float32)
    crop = np.pad(crop, 1)  # a face cut by the crop edge still closes
    up = cv2.resize(crop, None, fx=_UPSAMPLE, fy=_UPSAMPLE, interpolation=cv2.INTER_LINEAR)
    contours, _ = cv2.findContours(
        (up >= 0.5).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    # upsampled index -> crop index (bilinear resize maps centres: i -> (i + 0.5)/s - 0.5),
    # then undo the pad and the crop offset.
    pts = (c + 0.5) / _UPSAMPLE - 0.5 - 1.0
    pts[:, 0] += x0
    pts[:, 1] += y0
    return pts


def _touches(mask: Mask, other: Mask) -> bool:
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    return bool(np.any(grown & other))


def _on_border(mask: Mask) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def _color_pixels(rgb: npt.NDArray[np.uint8], face: Mask) -> npt.NDArray[np.uint8]:
    """Face pixels away from its edge (edge pixels mix in the side faces' shading)."""
    inner = cv2.erode(face.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return rgb[inner] if inner.sum() >= 4 else rgb[face]


def _faces(comp: Mask, height: F64, area: F64, p: PerceptionParams) -> list[tuple[Mask, float]]:
    """Flat top faces of a block component, highest first: (mask, height above table)."""
    faces: list[tuple[Mask, float]] = []
    remaining = comp & (height > p.min_height + p.level_tolerance)
    for _ in range(64):  # each round removes a height band: bounded by occluder height
        if float(area[remaining].sum()) < p.min_face_area:
            break
        top = float(np.percentile(height[remaining], 99.5))
        band = remaining & (np.abs(height - top) <= p.level_tolerance)
        n, lab = cv2.connectedComponents(band.astype(np.uint8), connectivity=8)
        for i in range(1, n):
            face = lab == i
            if float(area[face].sum()) >= p.min_face_area:
                faces.append((face, top))
        remaining &= height < top - p.level_tolerance
    return faces


def _support(faces: list[tuple[Mask, float]], k: int) -> float:
    """Height a face's object stands on: the highest lower face next to it (a stack), else the
    table (0). Faces are a few pixels apart at most where one block sits on another."""
    face, level = faces[k]
    grown = cv2.dilate(face.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    below = [
        lv for j, (f, lv) in enumerate(faces) if j != k and lv < level - 0.01 and (grown & f).any()
    ]
    return max(below, default=0.0)


def _fit_circle(pts: F64) -> tuple[F64, float]:
    """Least-squares (Kasa) circle through points: centre, radius."""
    a = np.column_stack([pts, np.ones(len(pts))])
    b = (pts**2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:2] / 2
    r = math.sqrt(max(float(sol[2] + c @ c), 0.0))
    return c, r


def _mug(
    comp: Mask, rim: Mask, maps: WorldMaps, height: F64, rgb: npt.NDArray[np.uint8],
    top: float, occluded: bool, p: PerceptionParams,
) -> _Raw:  # fmt: skip
    """Mug centre from the outer silhouette in world xy (per angular bin the farthest point is
    on the outer wall or rim; bins that reach much farther hold the handle), yaw from the
    handle's direction."""
    pts = np.column_stack([maps.x[comp], maps.y[comp]])
    centre = pts.mean(axis=0)
    radius = 0.04
    handle_bins = np.zeros(0, dtype=bool)
    outer = pts
    for _ in range(3):
        rel = pts - centre
        ang = np.arctan2(rel[:, 1], rel[:, 0])
        r = np.hypot(rel[:, 0], rel[:, 1])
        bins = ((ang + math.pi) / (2 * math.pi) * 72).astype(int) % 72
        far = np.full(72, -1.0)
        np.maximum.at(far, bins, r)
        arg = np.full(72, -1)
        for i in np.nonzero(far > 0)[0]:
            sel = np.nonzero(bins == i)[0]
            arg[i] = sel[np.argmax(r[sel])]
        filled = far > 0
        med = float(np.median(far[filled]))
        handle_bins = filled & (far > med + 0.006)
        keep = filled & ~handle_bins
        outer = pts[arg[keep]]
        if len(outer) < 8:
            break
        centre, radius = _fit_circle(outer)
    notes: list[str] = []
    rel = pts - centre
    dist = np.hypot(rel[:, 0], rel[:, 1])
    handle = pts[dist > radius + 0.006]
    conf = 0.9
    if len(handle) >= 5:
        hc = handle.mean(axis=0) - centre
        yaw = wrap_angle(math.atan2(hc[1], hc[0]) - _MUG_YAW_OFFSET)
    else:
        yaw = 0.0
        conf *= 0.6
        notes.append("mug handle not visible: yaw unknown")
    color, ccf = classify_color(_color_pixels(rgb, rim))
    if not 0.03 <= radius <= 0.06:
        conf *= 0.5
        notes.append(f"mug radius {radius:.3f} m is implausible")
    outline = _trace(comp)
    return _Raw(
        kind="mug", color=color, shape="mug",
        position=(float(centre[0]), float(centre[1]), p.table_z),
        yaw=yaw, size=(2 * radius, 2 * radius, top),
        confidence=conf * (0.5 + 0.5 * ccf) * (0.5 if occluded else 1.0),
        outline_px=(outline if outline is not None else np.zeros((0, 2))).astype(np.float32),
        occluded=occluded, notes=notes,
    )  # fmt: skip


def _block(
    face: Mask, level: float, support: float, rgb: npt.NDArray[np.uint8],
    camera: CameraInfo, occluded: bool, p: PerceptionParams,
) -> _Raw | None:  # fmt: skip
    outline = _trace(face)
    if outline is None:
        return None
    world = pixels_to_plane(outline, p.table_z + level, camera, p.pixel_offset)
    # The traced contour runs through the centres of the upsampled boundary pixels, half a
    # sub-pixel inside the edge; in metres on the face that is this much:
    centre = world.mean(axis=0)
    t = camera.world_from_camera
    rng = math.dist((t[3], t[7], t[11]), (centre[0], centre[1], p.table_z + level))
    fit = fit_shape(
        world, edge_offset=0.5 / _UPSAMPLE * rng / camera.fx, pixel_size=rng / camera.fx
    )
    if fit is None:
        return None
    notes: list[str] = []
    tall = level - support
    if tall > 1.5 * p.block_height:
        notes.append(
            f"top {tall:.3f} m above its support: a stack of about {round(tall / p.block_height)}"
            " blocks whose lower ones are hidden, or a tall object"
        )
    color, ccf = classify_color(_color_pixels(rgb, face))
    conf = fit.confidence * (0.5 + 0.5 * ccf)
    if color == "unknown":
        notes.append("colour matches none of the known colours")
    if fit.shape == "unknown":
        notes.append("top face matches none of the block shapes")
    if occluded:
        conf *= 0.5
        notes.append("partly occluded or cut by the image border: shape and centre uncertain")
    yaw = fit.yaw if SYMMETRY.get(fit.shape, 0.0) > 0 else 0.0
    return _Raw(
        kind="block", color=color, shape=fit.shape,
        position=(fit.centroid[0], fit.centroid[1], p.table_z + support + tall / 2),
        yaw=yaw, size=(fit.size, fit.size, tall), confidence=conf,
        outline_px=outline.astype(np.float32), occluded=occluded, notes=notes,
    )  # fmt: skip


def _name(raws: list[_Raw], scene: str, hints: Sequence[ObjectObservation]) -> list[Detection]:
    """Names per LDIP: `<colour>_block` / `<colour>_mug` with a `<shape>_block` alias; look-alike
    blocks (partially observable scene, gray or unknown colour) are `block_<n>` in order of
    x then y, unless `hints` (e.g. the last ground-truth scene) give names by nearest position.
    """
    order = sorted(range(len(raws)), key=lambda i: (raws[i].position[0], raws[i].position[1]))
    names: dict[int, tuple[str, list[str]]] = {}
    taken: set[str] = set()
    # Hints first: greedy by distance, same kind, within 5 cm.
    pairs = sorted(
        (math.dist(raws[i].position[:2], h.position[:2]), i, j)
        for i in range(len(raws))
        for j, h in enumerate(hints)
        if (h.kind == raws[i].kind or h.kind == "unknown")
    )
    used: set[int] = set()
    for dist, i, j in pairs:
        if dist > 0.05 or i in names or j in used or hints[j].name in taken:
            continue
        names[i] = (hints[j].name, list(hints[j].aliases))
        taken.add(hints[j].name)
        used.add(j)
    lookalike = scene.startswith("partial")
    shape_count: dict[str, int] = {}
    for r in raws:
        if r.kind == "block":
            shape_count[r.shape] = shape_count.get(r.shape, 0) + 1
    counter = 0
    for i in order:
        if i in names:
            continue
        r = raws[i]
        if r.kind == "block" and (lookalike or r.color in ("gray", "unknown")):
            counter += 1
            base = f"block_{counter}"
            aliases: list[str] = []
        else:
            colour = r.color if r.color != "unknown" else "unknown"
            base = f"{colour}_{r.kind}"
            aliases = (
                [f"{r.shape}_block"]
                if r.kind == "block" and r.shape != "unknown" and shape_count[r.shape] == 1
                else []
            )
        name, k = base, 2
        while name in taken:
            name, k = f"{base}_{k}", k + 1
        taken.add(name)
        names[i] = (name, aliases)
    out = []
    for i in order:
        r = raws[i]
        name, aliases = names[i]
        # Plain floats: numpy scalars do not encode on the wire.
        x, y, z = (round(float(v), 5) for v in r.position)
        sx, sy, sz = (round(float(v), 5) for v in r.size)
        obs = ObjectObservation(
            name=name, kind="mug" if r.kind == "mug" else "block", color=r.color,
            shape=r.shape, aliases=aliases, position=(x, y, z), yaw=round(float(r.yaw), 5),
            size=(sx, sy, sz), confidence=round(float(min(max(r.confidence, 0.0), 1.0)), 3),
            fixed=True if r.kind == "mug" else None,
        )  # fmt: skip
        out.append(Detection(obs, r.outline_px, r.occluded, tuple(r.notes)))
    return out


def perceive(
    rgb: npt.NDArray[np.uint8],
    depth: npt.NDArray[np.float32],
    camera: CameraInfo,
    scene: str = "observable",
    *,
    params: PerceptionParams | None = None,
    hints: Sequence[ObjectObservation] = (),
    frame_id: str = "",
) -> Perception:
    """Find the objects on the table in one RGB-D frame.

    Args:
        rgb: H x W x 3 uint8 colour image.
        depth: H x W float32 depth in metres along the optical axis (NaN/inf/far = no return).
        camera: intrinsics and camera-to-world pose of the frame.
        scene: "observable" (objects named by colour) or "partial" (look-alike blocks named
            `block_<n>`; their mass is not observable and needs `get_obj_mass`).
        params: thresholds; the LDIP defaults when None.
        hints: known objects (name, kind, approximate position) to name detections after.
        frame_id: copied into the result.

    Returns:
        A `Perception` whose `to_observation(header)` is the `SceneObservation` to publish.
        A frame without objects or with unusable depth gives an empty, low-confidence result
        whose notes say why.

    Raises:
        FrameError: arrays that do not match the camera, or an unusable camera.
    """
    p = params or PerceptionParams()
    validate_camera(camera)
    hw = (camera.height, camera.width)
    if rgb.shape != (*hw, 3) or rgb.dtype != np.uint8:
        raise FrameError("rgb", f"uint8 array of shape {(*hw, 3)}", f"{rgb.dtype} {rgb.shape}")
    if depth.shape != hw:
        raise FrameError("depth", f"array of shape {hw}", str(depth.shape))
    depth = depth.astype(np.float32, copy=False)
    notes: list[str] = []
    if scene.startswith("partial"):
        notes.append(
            "blocks look alike: mass and whether a block is fixed are not observable; "
            "call get_obj_mass(name) to tell them apart"
        )
    maps = backproject(depth, camera, p.pixel_offset)
    valid_frac = float(maps.valid.mean())
    if valid_frac < 0.05:
        notes.append(f"only {valid_frac:.0%} of pixels have a depth: nothing can be measured")
        return Perception(scene, [], 0.0, notes, frame_id)
    height = np.where(maps.valid, maps.z - p.table_z, np.nan)
    with np.errstate(invalid="ignore"):
        fg = maps.valid & (height > p.min_height) & (height <= p.occluder_height)
        occluder = (maps.valid & (height > p.occluder_height)) | ~maps.valid
    height = np.nan_to_num(height, nan=-1.0)
    # Drop specks and one-pixel bridges; the kernel must be odd-sized and centred, or opening
    # shifts every blob by a pixel.
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, cross) > 0
    area = _pixel_area(depth, camera)
    n, labels = cv2.connectedComponents(fg.astype(np.uint8), connectivity=8)
    raws: list[_Raw] = []
    x0, x1, y0, y1 = p.workspace
    for i in range(1, n):
        comp = labels == i
        if float(area[comp].sum()) < p.min_face_area:
            continue
        cx, cy = float(maps.x[comp].mean()), float(maps.y[comp].mean())
        if not (x0 <= cx <= x1 and y0 <= cy <= y1):
            continue
        occluded = _touches(comp, occluder) or _on_border(comp)
        top = float(np.percentile(height[comp], 99.5))
        if top >= p.mug_min_height:
            rim = comp & (height > top - 0.01)
            rim_pts = np.column_stack([maps.x[rim], maps.y[rim]]).astype(np.float32)
            spread = 0.0
            hull_area = 0.0
            if len(rim_pts) >= 3:
                (_, _), spread = cv2.minEnclosingCircle(rim_pts)
                hull_area = float(cv2.contourArea(cv2.convexHull(rim_pts)))
            rim_area = float(area[rim].sum())
            # A mug's rim is a thin ring: wide, yet covering little of its own convex hull.
            if spread >= p.mug_min_radius and rim_area < 0.6 * hull_area:
                raws.append(_mug(comp, rim, maps, height, rgb, top, occluded, p))
                continue
        faces = _faces(comp, height, area, p)
        for k, (face, level) in enumerate(faces):
            raw = _block(face, level, _support(faces, k), rgb, camera, occluded, p)
            if raw is not None:
                raws.append(raw)
    detections = _name(raws, scene, hints)
    for d in detections:
        notes.extend(f"{d.observation.name}: {note}" for note in d.notes)
    if not detections:
        notes.append("no objects found above the table")
        confidence = 0.2
    else:
        confidence = float(np.mean([d.observation.confidence for d in detections]))
    if valid_frac < 0.5:
        notes.append(f"only {valid_frac:.0%} of pixels have a depth")
        confidence *= valid_frac
    return Perception(scene, detections, round(float(confidence), 3), notes, frame_id)
