"""`triplebus bench perception`: accuracy against the sim's ground truth on random scenes.

Each scene takes the observable scene's objects, keeps a random subset (1-4 blocks, 0-2 mugs),
gives the blocks random colours and shapes, and lets the sim randomize positions and yaws
(`layout_seed`); the arm stays at home and may occlude. An object counts as occluded when
something stands above its footprint in the depth image or the footprint leaves the image.
Accuracy targets apply to unoccluded objects.

The sim (and so pybullet) is imported only here, when the benchmark runs.
"""

from __future__ import annotations

import json
import math
import random
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from triplebus.services.perception._classify import SYMMETRY, wrap_angle
from triplebus.services.perception._draw import annotate, project_points
from triplebus.services.perception._geometry import backproject
from triplebus.services.perception._perceive import PerceptionParams, perceive

__all__ = ["BenchObject", "run_bench", "scene_variant"]

_PALETTE: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.7, 0.15, 1.0),
    "blue": (0.1, 0.25, 0.9, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
    "white": (0.95, 0.95, 0.95, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
}
_VISUALS = {"square": "cube", "triangle": "triangular_prism", "circle": "cylinder",
            "hexagon": "hexagonal_prism"}  # fmt: skip
_MATCH_RADIUS = 0.03


@dataclass(frozen=True, slots=True)
class BenchObject:
    """Ground truth of one object in a benchmark scene."""

    name: str
    kind: str
    color: str
    shape: str
    position: tuple[float, float, float]
    yaw: float
    occluded: bool


def scene_variant(base: Any, seed: int) -> Any:
    """A `SceneSpec` with a random subset of the base scene's objects, blocks recoloured and
    reshaped at random (deterministic in `seed`)."""
    rng = random.Random(seed)
    blocks = [o for o in base.objects if o.kind == "block"]
    mugs = [o for o in base.objects if o.kind == "mug"]
    keep_blocks = rng.sample(blocks, rng.randint(1, len(blocks)))
    keep_mugs = rng.sample(mugs, rng.randint(0, len(mugs)))
    objects = []
    for i, o in enumerate(keep_blocks):
        colour = rng.choice(sorted(_PALETTE))
        shape = rng.choice(sorted(_VISUALS))
        objects.append(replace(
            o, name=f"obj{i}", aliases=(), goal_key="", color=colour, rgba=_PALETTE[colour],
            shape=shape, visual=_VISUALS[shape],
        ))  # fmt: skip
    objects.extend(keep_mugs)
    return replace(base, name=f"bench{seed}", objects=tuple(objects))


def _occluded(
    world: Any, spec_obj: Any, pos: Any, depth: Any, cam: Any, p: PerceptionParams
) -> bool:
    """Something above the object's footprint, or the footprint outside the image."""
    top = spec_obj.size[2] if spec_obj.kind == "block" else 0.103
    radius = 0.03 if spec_obj.kind == "block" else 0.085
    ang = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    ring = [(pos[0] + r * math.cos(a), pos[1] + r * math.sin(a)) for r in (0.0, radius / 2, radius)
            for a in (ang if r else [0.0])]  # fmt: skip
    pts = np.array([[x, y, p.table_z + top] for x, y in ring])
    uv = project_points(pts, cam, p.pixel_offset)
    h, w = depth.shape
    if np.any((uv[:, 0] < 1) | (uv[:, 1] < 1) | (uv[:, 0] > w - 2) | (uv[:, 1] > h - 2)):
        return True
    maps = backproject(depth, cam, p.pixel_offset)
    return any(maps.z[v, u] - p.table_z > top + 0.015 for u, v in np.round(uv).astype(int))


def _shape_of(visual: str) -> str:
    return {v: k for k, v in _VISUALS.items()}.get(visual, "mug")


def run_bench(scenes: int = 100, width: int = 640, height: int = 480, out: Path | None = None,
              seed0: int = 0) -> dict[str, Any]:  # fmt: skip
    """Run the accuracy benchmark; returns the figures as one JSON-able dict.

    Raises:
        ImportError: the sim package (pybullet) is not installed.
    """
    from triplebus.services.sim import SimWorld, load_scene

    p = PerceptionParams()
    base = load_scene("observable")
    n_det = n_tp = n_gt = n_gt_clear = n_tp_clear = 0
    colour_ok = shape_ok = n_clear_matched = 0
    pos_err: list[float] = []
    pos_err_all: list[float] = []
    yaw_err: list[float] = []
    mug_yaw_err: list[float] = []
    per_scene_s: list[float] = []
    confusions: list[str] = []
    false_pos: list[str] = []
    n_conf = n_conf_tp = 0
    saved: list[Any] = []
    for k in range(scenes):
        seed = seed0 + k
        world = SimWorld(scene_variant(base, seed))
        try:
            world.reset(layout_seed=seed)
            rgb, depth, cam = world.render_rgbd(width, height)
            truth = []
            for o in world.spec.objects:
                pos, yaw = world.object_world_pose(o.name)
                truth.append(BenchObject(
                    o.name, o.kind, o.color, _shape_of(o.visual),
                    (float(pos[0]), float(pos[1]), float(pos[2])),
                    float(yaw), _occluded(world, o, pos, depth, cam, p),
                ))  # fmt: skip
        finally:
            world.close()
        t0 = time.perf_counter()
        result = perceive(rgb, depth, cam, params=p, frame_id=f"scene{seed}")
        per_scene_s.append(time.perf_counter() - t0)
        dets = result.objects
        n_det += len(dets)
        n_gt += len(truth)
        pairs = sorted(
            (math.dist(d.position[:2], t.position[:2]), i, j)
            for i, d in enumerate(dets) for j, t in enumerate(truth)
        )  # fmt: skip
        used_d: set[int] = set()
        used_t: set[int] = set()
        for dist, i, j in pairs:
            if dist > _MATCH_RADIUS or i in used_d or j in used_t:
                continue
            used_d.add(i)
            used_t.add(j)
            d, t = dets[i], truth[j]
            n_tp += 1
            err3 = math.dist(d.position, t.position)
            pos_err_all.append(err3)
            if t.occluded:
                continue
            n_tp_clear += 1
            n_clear_matched += 1
            pos_err.append(err3)
            colour_ok += d.color == t.color
            shape_ok += d.shape == t.shape
            if d.color != t.color or d.shape != t.shape:
                confusions.append(f"scene {seed}: {t.color} {t.shape} seen as {d.color} {d.shape}")
            period = SYMMETRY.get(t.shape, 0.0)
            if t.kind == "mug":
                mug_yaw_err.append(abs(wrap_angle(d.yaw - t.yaw)))
            elif period > 0 and d.shape == t.shape:
                yaw_err.append(abs(wrap_angle(d.yaw - t.yaw, period)))
        n_gt_clear += sum(not t.occluded for t in truth)
        n_conf += sum(d.confidence >= 0.6 for d in dets)
        n_conf_tp += sum(dets[i].confidence >= 0.6 for i in used_d)
        for i, d in enumerate(dets):
            if i not in used_d:
                near = min((math.dist(d.position[:2], t.position[:2]) for t in truth), default=0.0)
                occl = any(t.occluded for t in truth)
                false_pos.append(
                    f"scene {seed}: {d.name} ({d.shape}, conf {d.confidence:.2f}) "
                    f"{1000 * near:.0f} mm from the nearest object"
                    + (" (scene has occlusion)" if occl else "")
                )
        if out is not None and len(saved) < 4:
            saved.append(annotate(rgb, result, cam))

    def p95(v: list[float], scale: float) -> float | None:
        return scale * float(np.percentile(v, 95)) if v else None

    figures: dict[str, Any] = {
        "scenes": scenes,
        "resolution": [width, height],
        "objects": n_gt,
        "unoccluded_objects": n_gt_clear,
        "detections": n_det,
        "precision": n_tp / n_det if n_det else 0.0,
        "precision_confident": n_conf_tp / n_conf if n_conf else 0.0,
        "recall": n_tp / n_gt if n_gt else 0.0,
        "recall_unoccluded": n_tp_clear / n_gt_clear if n_gt_clear else 0.0,
        "color_accuracy": colour_ok / n_clear_matched if n_clear_matched else 0.0,
        "shape_accuracy": shape_ok / n_clear_matched if n_clear_matched else 0.0,
        "position_error_mm_mean": 1000 * float(np.mean(pos_err)) if pos_err else None,
        "position_error_mm_p95": 1000 * float(np.percentile(pos_err, 95)) if pos_err else None,
        "position_error_mm_p95_all": p95(pos_err_all, 1000.0),
        "yaw_error_deg_mean": math.degrees(float(np.mean(yaw_err))) if yaw_err else None,
        "yaw_error_deg_p95": math.degrees(float(np.percentile(yaw_err, 95))) if yaw_err else None,
        "mug_yaw_error_deg_p95": p95(mug_yaw_err, math.degrees(1.0)),
        "perceive_ms_mean": 1000 * float(np.mean(per_scene_s)),
        "confusions": confusions[:20],
        "false_positives": false_pos[:20],
    }  # fmt: skip
    if out is not None and saved:
        out.mkdir(parents=True, exist_ok=True)
        rows = [np.hstack(saved[i : i + 2]) for i in range(0, len(saved) - 1, 2)] or [saved[0]]
        path = out / "perception_frames.png"
        cv2.imwrite(str(path), np.vstack(rows))
        figures["annotated_png"] = str(path)
    return figures


def format_table(fig: dict[str, Any]) -> str:
    """The figures as a readable table, with the targets beside them."""

    def f(v: Any, spec: str) -> str:
        return "n/a" if v is None else format(v, spec)

    counts = f"{fig['scenes']} / {fig['objects']} / {fig['unoccluded_objects']}"
    rows = [
        ("scenes / objects / unoccluded", counts, ""),
        ("resolution", "x".join(map(str, fig["resolution"])), ""),
        ("detection precision", f(fig["precision"], ".2%"), ""),
        ("detection precision (confidence >= 0.6)", f(fig["precision_confident"], ".2%"), ""),
        ("detection recall (all)", f(fig["recall"], ".2%"), ""),
        ("detection recall (unoccluded)", f(fig["recall_unoccluded"], ".2%"), ""),
        ("colour accuracy (unoccluded)", f(fig["color_accuracy"], ".2%"), ">= 99%"),
        ("shape accuracy (unoccluded)", f(fig["shape_accuracy"], ".2%"), ">= 99%"),
        ("position error mean (mm)", f(fig["position_error_mm_mean"], ".2f"), ""),
        ("position error p95 (mm)", f(fig["position_error_mm_p95"], ".2f"), "<= 5"),
        ("position error p95, incl. occluded (mm)", f(fig["position_error_mm_p95_all"], ".2f"), ""),
        ("yaw error mod symmetry mean (deg)", f(fig["yaw_error_deg_mean"], ".2f"), ""),
        ("yaw error mod symmetry p95 (deg)", f(fig["yaw_error_deg_p95"], ".2f"), ""),
        ("mug yaw error p95 (deg)", f(fig["mug_yaw_error_deg_p95"], ".2f"), ""),
        ("perceive() mean (ms)", f(fig["perceive_ms_mean"], ".1f"), ""),
    ]  # fmt: skip
    w = max(len(r[0]) for r in rows)
    lines = [f"{'metric':<{w}}  {'value':>14}  target", "-" * (w + 24)]
    lines += [f"{a:<{w}}  {b:>14}  {c}" for a, b, c in rows]
    lines += [f"  confusion: {c}" for c in fig["confusions"]]
    lines += [f"  false positive: {c}" for c in fig["false_positives"]]
    if "annotated_png" in fig:
        lines.append(f"annotated frames: {fig['annotated_png']}")
    return "\n".join(lines)


def dumps(fig: dict[str, Any]) -> str:
    """One JSON object."""
    return json.dumps(fig, sort_keys=True)
