"""`triplebus bench pipeline`: where an episode's time goes when the LLM is taken out.

Runs real episodes through the full set of processes with the offline `rules` backend (its
"LLM" time is near zero and is subtracted anyway, from the recorded LLM exchanges), and
times retrieval on a 1,000-demonstration library in-process with the real embedder.

Overhead per episode = total - LLM time - time the sim spent running the policy itself
(physics), i.e. bus hops, scene observation, retrieval, the supervisor, sim setup.
"""

from __future__ import annotations

import json
import statistics
from datetime import datetime
from pathlib import Path
from typing import Any

from triplebus.cli._run import DEMO_INSTRUCTIONS
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub, submit
from triplebus.schemas import EpisodeResult

__all__ = ["run_bench_pipeline"]


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    if len(xs) == 1:
        return xs[0]
    return statistics.quantiles(xs, n=100, method="inclusive")[int(q) - 1]


def run_bench_pipeline(episodes: int, out: str, as_json: bool, n_demos: int) -> int:
    """Run the measurements and print a table (or one JSON object)."""
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    console = Console(stderr=True)
    run_dir = Path(out or f"runs/bench-pipeline-{datetime.now():%Y%m%d-%H%M%S}")
    procs = [
        ProcSpec(role=r)
        for r in ("sim", "library", "simplifier", "solver", "summarizer", "supervisor")
    ]
    cfg = DeploymentConfig(ns="benchpipe", hub=free_hub(), run_dir=str(run_dir), processes=procs)
    # Learning off: this measures the episode loop; learning adds its own (verified) episodes.
    dep = Deployment(cfg, {"supervisor": ["learn=false", "concurrency=1"]})
    results: list[EpisodeResult] = []
    with dep.controller() as node:
        dep.start()
        try:
            with console.status("starting processes…"):
                dep.wait_ready(node)
            texts = [t for t in DEMO_INSTRUCTIONS if "moon" not in t]
            submit(node, texts[0], timeout=120)  # warm-up: first-call imports and caches
            with Progress(console=console, transient=True) as bar:
                job = bar.add_task("episodes", total=episodes)
                for i in range(episodes):
                    results.append(submit(node, texts[i % len(texts)], timeout=120))
                    bar.advance(job)
        finally:
            dep.stop()

    stages: dict[str, list[float]] = {}
    overhead: list[float] = []
    for r in results:
        for k, v in r.stage_latency_s.items():
            stages.setdefault(k, []).append(v * 1000)
        policy = r.stage_latency_s.get("sim_policy", 0.0)
        overhead.append((r.stage_latency_s["total"] - r.llm_latency_s - policy) * 1000)
    with console.status(f"retrieval on a {n_demos}-demonstration library…"):
        from triplebus.services.library import bench_retrieval

        retrieval = bench_retrieval(n_demos=n_demos, n_queries=200)
    figures: dict[str, Any] = {
        "episodes": len(results),
        "outcomes": {
            o: sum(1 for r in results if r.outcome == o) for o in {r.outcome for r in results}
        },
        "stage_ms": {k: {"p50": _pct(v, 50), "p95": _pct(v, 95)} for k, v in stages.items()},
        "overhead_ms": {"p50": _pct(overhead, 50), "p95": _pct(overhead, 95)},
        "llm_ms_p50": _pct([r.llm_latency_s * 1000 for r in results], 50),
        "retrieval_1k": retrieval,
        "targets": {
            "retrieval_p95_ms<=10": retrieval["p95_ms"] <= 10.0,
            "overhead_p50_ms<=50": _pct(overhead, 50) <= 50.0,
        },
    }
    if as_json:
        print(json.dumps(figures))
        return 0
    table = Table(
        title=f"triplebus bench pipeline ({len(results)} episodes, rules backend, "
        "LLM time excluded)"
    )
    table.add_column("stage")
    table.add_column("p50 ms", justify="right")
    table.add_column("p95 ms", justify="right")
    for k, v in figures["stage_ms"].items():
        table.add_row(k, f"{v['p50']:.1f}", f"{v['p95']:.1f}")
    table.add_row(
        "[bold]non-LLM overhead[/]",
        f"{figures['overhead_ms']['p50']:.1f}",
        f"{figures['overhead_ms']['p95']:.1f}",
    )
    table.add_row(
        f"retrieval, {n_demos} demos (in-process)",
        f"{retrieval['p50_ms']:.2f}",
        f"{retrieval['p95_ms']:.2f}",
    )
    Console().print(table)
    for k, ok in figures["targets"].items():
        print(f"target {k}: {'met' if ok else 'NOT met'}")
    return 0
