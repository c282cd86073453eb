"""`triplebus bench perception` and `triplebus perceive`, contributed to the umbrella CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["register", "register_bench"]


def _bench(args: argparse.Namespace) -> int:
    from triplebus.services.perception._bench import dumps, format_table, run_bench

    fig = run_bench(args.scenes, args.width, args.height, Path(args.out) if args.out else None,
                    args.seed)  # fmt: skip
    print(dumps(fig) if args.json else format_table(fig))
    return 0


def _perceive(args: argparse.Namespace) -> int:
    import cv2
    from triplebus.services.perception._draw import annotate
    from triplebus.services.perception._perceive import perceive
    from triplebus.services.sim import SimWorld, load_scene

    world = SimWorld(load_scene(args.scene))
    try:
        world.reset(layout_seed=args.layout_seed)
        rgb, depth, cam = world.render_rgbd(args.width, args.height)
    finally:
        world.close()
    result = perceive(rgb, depth, cam, args.scene)
    if args.render:
        cv2.imwrite(args.render, annotate(rgb, result, cam))
    out = {
        "confidence": result.confidence,
        "notes": result.notes,
        "objects": [
            {"name": o.name, "kind": o.kind, "color": o.color, "shape": o.shape,
             "aliases": o.aliases, "position": o.position, "yaw": o.yaw, "size": o.size,
             "confidence": o.confidence}
            for o in result.objects
        ],
    }  # fmt: skip
    print(json.dumps(out, indent=2))
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add `triplebus perceive`: render the sim's camera once, perceive, print JSON."""
    p = sub.add_parser("perceive", help="render the sim camera, run perception, print objects")
    p.add_argument("--scene", default="observable", help="sim scene (observable, partial)")
    p.add_argument("--layout-seed", type=int, default=None, help="randomized layout seed")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--render", metavar="PNG", help="also save the annotated frame here")
    p.set_defaults(func=_perceive)


def register_bench(bench_sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add `triplebus bench perception`."""
    p = bench_sub.add_parser(
        "perception", help="perception accuracy on randomized sim scenes",
        description="Detection precision/recall, colour and shape accuracy, position and yaw "
        "error of perception against the sim's ground truth on randomized scenes.",
    )  # fmt: skip
    p.add_argument("--scenes", type=int, default=100, help="number of random scenes")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--seed", type=int, default=0, help="first scene seed")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="DIR", help="save annotated frames (PNG) here")
    p.set_defaults(func=_bench)
