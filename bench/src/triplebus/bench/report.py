"""Markdown report with matplotlib PNG plots of a benchmark run's figures.

Plots: SR and Err by complexity level, by task family, per method, and per epoch when there
is more than one. All are written next to `report.md` and linked from it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from triplebus.bench.levels import LEVELS
from triplebus.bench.metrics import Row

__all__ = ["RULES_NOTE", "TASK_ORDER_NOTE", "write_report"]

RULES_NOTE = (
    "With the offline `rules` backend the methods differ only in pipeline structure (which "
    "stages run, how many attempts, whether retrieval and learning happen): the rules planner "
    "ignores prompt wording, so the CFR / FLTRNN / VOYAGER prompt templates change nothing "
    "there. The prompts matter with a real model (`--backend openai:MODEL@URL`)."
)

TASK_ORDER_NOTE = (
    "Tasks 63 and 66 of LDIP1_v1 depend on where the previous task left the arm. The pipeline "
    "resets the scene for every episode and our re-grounded goals are computed the same way "
    "(reset, then the reference code), so they are consistent with what an episode can reach; "
    "the published goals of those two tasks encode the chained start and are reported as "
    "they are (the 'published' columns)."
)


def _fmt(stat: dict[str, Any], key: str, pct: bool) -> str:
    v, s = stat.get(key, 0.0), stat.get(f"{key}_std", 0.0)
    runs = stat.get("runs", 1)
    if pct:
        return f"{v:.1%}" + (f" ± {s:.1%}" if runs > 1 else "")
    return f"{v:.4f}" + (f" ± {s:.4f}" if runs > 1 else "")


def _table(title: str, groups: dict[str, dict[str, Any]], label: str) -> list[str]:
    lines = [
        f"### {title}",
        "",
        f"| {label} | tasks | SR | Err | ESR |",
        "|---|---:|---:|---:|---:|",
    ]
    for k, st in groups.items():
        lines.append(
            f"| {k} | {st.get('tasks', 0)} | {_fmt(st, 'sr', True)} | "
            f"{_fmt(st, 'err', False)} | {_fmt(st, 'esr', True)} |"
        )
    return [*lines, ""]


def _bar_plot(
    path: Path, title: str, series: dict[str, dict[str, dict[str, Any]]], categories: Sequence[str]
) -> None:
    """SR (top) and Err (bottom) per category, one bar group per series (method)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax_sr, ax_err) = plt.subplots(
        2, 1, figsize=(max(6.0, 0.7 * len(categories) + 3), 6.5), sharex=True
    )
    x = np.arange(len(categories))
    width = 0.8 / max(1, len(series))
    for i, (name, groups) in enumerate(series.items()):
        sr = [groups.get(c, {}).get("sr", 0.0) for c in categories]
        sr_s = [groups.get(c, {}).get("sr_std", 0.0) for c in categories]
        err = [groups.get(c, {}).get("err", 0.0) for c in categories]
        err_s = [groups.get(c, {}).get("err_std", 0.0) for c in categories]
        off = x + (i - (len(series) - 1) / 2) * width
        ax_sr.bar(off, sr, width, yerr=sr_s, label=name, capsize=2)
        ax_err.bar(off, err, width, yerr=err_s, label=name, capsize=2)
    ax_sr.set_ylabel("SR")
    ax_sr.set_ylim(0, 1.05)
    ax_err.set_ylabel("Err (L1)")
    ax_sr.set_title(title)
    ax_err.set_xticks(x, list(categories), rotation=30, ha="right")
    ax_sr.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _epoch_plot(path: Path, methods: dict[str, dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_sr, ax_err) = plt.subplots(1, 2, figsize=(9, 3.5))
    for name, m in methods.items():
        ep = m.get("by_epoch", {})
        xs = sorted(int(e) for e in ep)
        ax_sr.plot(xs, [ep[str(e)]["sr"] for e in xs], marker="o", label=name)
        ax_err.plot(xs, [ep[str(e)]["err"] for e in xs], marker="o", label=name)
    ax_sr.set_xlabel("epoch")
    ax_err.set_xlabel("epoch")
    ax_sr.set_ylabel("SR")
    ax_err.set_ylabel("Err (L1)")
    ax_sr.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_report(out: str | Path, figures: dict[str, Any], rows: Sequence[Row]) -> Path:
    """Write `report.md` and its PNG plots into `out`; returns the Markdown path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    methods: dict[str, dict[str, Any]] = figures.get("methods", {})
    opts = figures.get("options", {})
    lines = [
        f"# LDIP benchmark: {Path(str(figures.get('file', '?'))).name}",
        "",
        f"- file: `{figures.get('file', '?')}` (sha256 `{str(figures.get('digest', ''))[:16]}`), "
        f"scene `{figures.get('scene', '?')}`, {figures.get('tasks', 0)} tasks, "
        f"{figures.get('episodes', 0)} episodes",
        f"- methods: {', '.join(methods) or '—'}; runs {opts.get('runs', 1)}; epochs "
        f"{opts.get('epochs', 0)} (library mode `{opts.get('library_mode', '?')}`); workers "
        f"{opts.get('workers', '?')}; backends {', '.join(opts.get('backends') or []) or 'rules'}",
        f"- wall time {figures.get('wall_time_s', 0.0):.1f} s (re-grounding "
        f"{figures.get('reground_wall_s', 0.0):.1f} s); per deployment: "
        + ", ".join(f"{k} {v:.1f} s" for k, v in figures.get("deployment_wall_s", {}).items()),
        "",
        "Errors are L1 (the published metric); success iff error < 0.05. 'Re-grounded' scores "
        "against goals our simulator reached by running each reference code; 'published' "
        "against the file's own goals.",
        "",
        "## Overall",
        "",
        "| method | tasks | SR | Err | ESR | SR (published) | Err (published) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, m in methods.items():
        o, p = m["overall"], m["overall_published"]
        lines.append(
            f"| {name} | {o['tasks']} | {_fmt(o, 'sr', True)} | {_fmt(o, 'err', False)} | "
            f"{_fmt(o, 'esr', True)} | {_fmt(p, 'sr', True) if p['tasks'] else '—'} | "
            f"{_fmt(p, 'err', False) if p['tasks'] else '—'} |"
        )
    lines.append("")
    fid = figures.get("reground_fidelity") or {}
    if fid:
        lines += [
            f"Re-grounded vs published goals: {fid.get('match_rate', 0.0):.1%} within the "
            f"success threshold, mean L1 {fid.get('mean_l1', 0.0):.4f}, median "
            f"{fid.get('median_l1', 0.0):.4f} (n = {fid.get('n', 0)}).",
            "",
        ]
    lines += [RULES_NOTE, "", TASK_ORDER_NOTE, ""]

    levels = [str(lv) for lv in LEVELS]
    families = sorted({r.family for r in rows})
    plots: list[tuple[str, str]] = []
    if methods:
        _bar_plot(
            out / "by_level.png",
            "SR and Err by complexity level",
            {n: m["by_level"] for n, m in methods.items()},
            levels,
        )
        _bar_plot(
            out / "by_family.png",
            "SR and Err by task family",
            {n: m["by_family"] for n, m in methods.items()},
            families,
        )
        _bar_plot(
            out / "methods.png",
            "SR and Err per method",
            {"all tasks": {n: m["overall"] for n, m in methods.items()}},
            list(methods),
        )
        plots += [
            ("by_level.png", "By complexity level"),
            ("by_family.png", "By family"),
            ("methods.png", "Per method"),
        ]
        if any("by_epoch" in m for m in methods.values()):
            _epoch_plot(out / "epochs.png", methods)
            plots.append(("epochs.png", "Per epoch"))
    for name, m in methods.items():
        lines += [f"## {name}", ""]
        lines += _table("By complexity level (re-grounded goals)", m["by_level"], "level")
        lines += _table("By family (re-grounded goals)", m["by_family"], "family")
        if m.get("by_family_published"):
            lines += _table("By family (published goals)", m["by_family_published"], "family")
        if "by_epoch" in m:
            lines += _table("By epoch", m["by_epoch"], "epoch")
    libs = figures.get("library") or []
    if libs:
        lines += [
            "## Library after each pass",
            "",
            "Epoch -1 is the library as the deployment started (seed demonstrations and "
            "APIs). 'learned here' = APIs added since then.",
            "",
            "| method | run | epoch | version | demos | APIs | learned here | non-built-in APIs |",
            "|---|---:|---:|---:|---:|---:|---|---|",
        ]
        for lib in libs:
            new = ", ".join(lib.get("new", [])) or "—"
            learned = ", ".join(lib.get("learned", [])) or "—"
            lines.append(
                f"| {lib.get('method')} | {lib.get('run')} | {lib.get('epoch')} | "
                f"{lib.get('version', '?')} | {lib.get('n_demos', '?')} | "
                f"{lib.get('n_apis', '?')} | {new} | {learned} |"
            )
        lines.append("")
    lines += [
        "## Complexity levels",
        "",
        "level = 1 + min(implicit terms, 3) + length bucket of the reference code's API "
        "calls (1-2 → 0, 3-5 → 1, 6-10 → 2, ≥ 11 → 3); see `triplebus.bench.levels`.",
        "",
    ]
    lines += ["## Plots", ""] + [f"### {t}\n\n![{t}]({f})\n" for f, t in plots]
    failed = [r for r in rows if not r.success]
    if failed:
        lines += [
            "## Failed episodes (first 30)",
            "",
            "| method | epoch | # | outcome | err | instruction | why |",
            "|---|---:|---:|---|---:|---|---|",
        ]
        for r in failed[:30]:
            why = (r.error or "").replace("|", "/").replace("\n", " ")[:90]
            err = f"{r.err:.3f}" if r.err is not None else "—"
            lines.append(
                f"| {r.method} | {r.epoch} | {r.index} | {r.outcome} | {err} | "
                f"{r.instruction.replace('|', '/')[:70]} | {why} |"
            )
        lines.append("")
    md = out / "report.md"
    md.write_text("\n".join(lines), encoding="utf-8")
    return md
