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


def _cell(text: Any, n: int = 0) -> str:
    """Text fit for one Markdown table cell (no pipes or newlines; cut to `n` characters)."""
    t = str(text).replace("|", "/").replace("\n", " ").strip()
    return t[: n - 1] + "…" if n and len(t) > n else t


def _in_run_order(figures: dict[str, Any], d: dict[str, Any]) -> dict[str, Any]:
    """`d` (keyed by method) in the order the run was asked for its methods."""
    order = [m for m in (figures.get("options") or {}).get("methods", []) if m in d]
    return {m: d[m] for m in [*order, *(m for m in d if m not in order)]}


def _header_extra(figures: dict[str, Any]) -> list[str]:
    """The lines of the header that say which tasks ran and whether the run is complete."""
    out = []
    opts = figures.get("options") or {}
    if opts.get("sets") or opts.get("model_service"):
        sets = " ".join(f"`--set {x}`" for x in opts.get("sets") or []) or "—"
        out.append(f"- model service: `{opts.get('model_service') or '—'}`; overrides: {sets}")
    sub = figures.get("subset") or {}
    if sub:
        levels = sub.get("by_level") or {}
        per = "; ".join(f"level {lv}: {', '.join(map(str, ix))}" for lv, ix in levels.items())
        out.append(f"- tasks: {sub.get('how') or '—'} — indices (0-based) by level: {per or '—'}")
    planned = figures.get("planned_episodes")
    if planned is not None:
        state = "complete" if figures.get("complete") else "**incomplete**"
        if figures.get("interrupted"):
            state += " (interrupted: resume with `triplebus bench ldip --resume DIR`)"
        out.append(
            f"- episodes {figures.get('episodes', 0)} of {planned} planned: {state}; "
            f"sessions {len(figures.get('sessions') or []) or 1}"
        )
    return out


def _code_lines(figures: dict[str, Any], rows: Sequence[Row]) -> list[str]:
    """Which code ran the episodes: one line per commit the run's sessions recorded (a resumed
    run may span several), with the episodes of each method it ran."""
    code_of: dict[str, str] = {}
    for s in figures.get("sessions") or []:
        code = s.get("code") or {}
        commit = str(code.get("commit") or "")
        if commit:
            label = f"`{commit[:10]}`" + (" with local changes" if code.get("dirty") else "")
        else:
            label = f"version {code['version']} (no commit)" if code else "not recorded"
        code_of[str(s.get("session", ""))] = label
    if not code_of:
        return []
    ran: dict[str, dict[str, int]] = {}
    for r in rows:
        per = ran.setdefault(code_of.get(r.session, "not recorded"), {})
        per[r.method] = per.get(r.method, 0) + 1
    order = ["not recorded", *code_of.values()]  # rows before sessions recorded come first
    parts = [
        f"{label}: " + ", ".join(f"{m} {n}" for m, n in ran[label].items())
        for label in dict.fromkeys(order)
        if label in ran
    ]
    return [f"- code that ran the episodes: {'; '.join(parts) or '—'}"]


def _comparison(figures: dict[str, Any]) -> list[str]:
    """One table of every method: n, SR, Err, ESR and SR per complexity level."""
    methods: dict[str, dict[str, Any]] = figures.get("methods", {})
    if not methods:
        return []
    order = list(_in_run_order(figures, methods))
    levels = sorted({int(lv) for m in methods.values() for lv in m.get("by_level", {})})
    n_level = {
        lv: max(methods[m]["by_level"].get(str(lv), {}).get("tasks", 0) for m in order)
        for lv in levels
    }
    head = " | ".join(f"L{lv} (n={n_level[lv]})" for lv in levels)
    lines = [
        "## Methods compared",
        "",
        "SR / Err / ESR of the last epoch against the re-grounded goals; n = tasks scored; "
        "one column per complexity level (SR).",
        "",
        f"| method | n | SR | Err | ESR | {head} |",
        "|---|---:|---:|---:|---:|" + "---:|" * len(levels),
    ]
    for name in order:
        m = methods[name]
        o = m["overall"]
        per = " | ".join(
            _fmt(m["by_level"][str(lv)], "sr", True) if str(lv) in m["by_level"] else "—"
            for lv in levels
        )
        lines.append(
            f"| {name} | {o['tasks']} | {_fmt(o, 'sr', True)} | {_fmt(o, 'err', False)} | "
            f"{_fmt(o, 'esr', True)} | {per} |"
        )
    return [*lines, ""]


def _s(x: float) -> str:
    return f"{x:.3f}" if x < 1 else f"{x:.1f}"


def _cost_section(costs: dict[str, dict[str, Any]]) -> list[str]:
    if not costs:
        return []
    lines = [
        "## Cost per stage",
        "",
        "Seconds per episode (all epochs and runs): `wall` is submit to result at the bench "
        "controller, `episode` the supervisor's own total; each stage as the supervisor timed "
        "its requests (bus, queueing and the role's work; `sim_policy` is the program inside "
        "`execute`), over the episodes that ran it. Model time is what the roles' LLM clients "
        "measured around each call.",
        "",
    ]
    stages = list(dict.fromkeys(s for c in costs.values() for s in c.get("stages", {})))
    lines += [
        "| method | n | wall median | wall p90 | episode median | model s median | "
        + " | ".join(f"{st} med / p90" for st in stages)
        + " |",
        "|---|---:|---:|---:|---:|---:|" + "---:|" * len(stages),
    ]
    for name, c in costs.items():
        cells = []
        for st in stages:
            d = c.get("stages", {}).get(st)
            cells.append(f"{_s(d['median'])} / {_s(d['p90'])}" if d else "—")
        lines.append(
            f"| {name} | {c['episodes']} | {_s(c['wall_s']['median'])} | "
            f"{_s(c['wall_s']['p90'])} | {_s(c['episode_s']['median'])} | "
            f"{_s(c['llm_s']['median'])} | " + " | ".join(cells) + " |"
        )
    lines += [
        "",
        "### Model calls per role",
        "",
        "Tokens as the backend reported them (the rules backend reports none). tokens/s = "
        "tokens / model seconds over all of the role's calls; a call spends its time on both "
        "its prompt and its answer, so neither figure is the engine's raw speed.",
        "",
        "| method | role | calls | calls / episode | s / call | model s / episode (median, "
        "p90) | tokens in | tokens out | in / call | out / call | out tokens/s | "
        "in tokens/s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, c in costs.items():
        for role, r in c.get("roles", {}).items():
            pe = r["model_s_per_episode"]
            lines.append(
                f"| {name} | {role} | {r['calls']} | {r['calls_per_episode']:.2f} | "
                f"{_s(r['s_per_call'])} | {_s(pe['median'])}, {_s(pe['p90'])} | "
                f"{r['prompt_tokens']} | {r['completion_tokens']} | "
                f"{r['prompt_tokens_per_call']:.0f} | {r['completion_tokens_per_call']:.0f} | "
                f"{r['out_per_s']:.1f} | {r['in_per_s']:.1f} |"
            )
    return [*lines, ""]


def _failure_section(
    fails: dict[str, dict[str, Any]], gaps: dict[str, dict[str, int]]
) -> list[str]:
    if not fails:
        return []
    from triplebus.bench.failures import FAILURE_STAGES

    stages = [s for s in FAILURE_STAGES if any(s in f["stages"] for f in fails.values())]
    lines = [
        "## Where episodes fail",
        "",
        "Each unsuccessful episode (all epochs and runs) by the stage it ended in, read from "
        "the episode result's outcome, attempts and error (how: `triplebus.bench.failures`). "
        "`code` = no usable program (the solver refused its model's answer, or the sim's "
        "check refused the program before it ran); `execution` = the program raised while "
        "running; `feedback exhausted` = every attempt of a method with feedback failed; "
        "`goal missed` = it ran but the final state is off the goal.",
        "",
    ]
    if not stages:
        lines += ["No episode failed.", ""]
    else:
        lines += [
            "| method | episodes | failed | " + " | ".join(stages) + " |",
            "|---|---:|---:|" + "---:|" * len(stages),
        ]
        for name, f in fails.items():
            cells = " | ".join(str(f["stages"].get(s, {}).get("count", 0)) for s in stages)
            lines.append(f"| {name} | {f['episodes']} | {f['failed']} | {cells} |")
        lines.append("")
    for name, f in fails.items():
        if not f["stages"]:
            continue
        lines += [f"### {name}: examples", ""]
        for stage, st in f["stages"].items():
            details = ", ".join(f"{k} {v}" for k, v in st["details"].items())
            lines.append(f"- **{stage}** ({st['count']}{'; ' + details if details else ''})")
            for ex in st["examples"]:
                code = [c for c in ex["code"].strip().splitlines() if c.strip()]
                if not code:
                    tail = " — no code"
                elif len(code) <= 4:
                    tail = f" — code `{_cell('; '.join(c.strip() for c in code), 200)}`"
                else:
                    tail = f" — code ({len(code)} lines) ends `{_cell(code[-1], 80)}`"
                why = ex["error"] or (f"err {ex['err']:.3f}" if ex["err"] is not None else "—")
                lines.append(
                    f"  - #{ex['index']} (epoch {ex['epoch']}, {ex['attempts']} attempt(s)) "
                    f'"{_cell(ex["instruction"], 100)}": {_cell(why, 240)}{tail}'
                )
        lines.append("")
    if gaps:
        kinds = list(dict.fromkeys(k for g in gaps.values() for k in g))
        lines += [
            "### Summary stage (it never fails an episode)",
            "",
            "Successful episodes by what their summary taught the library.",
            "",
            "| method | " + " | ".join(kinds) + " |",
            "|---|" + "---:|" * len(kinds),
        ]
        for name, g in gaps.items():
            lines.append(f"| {name} | " + " | ".join(str(g.get(k, 0)) for k in kinds) + " |")
        lines.append("")
    return lines


def _learning_section(learning: list[dict[str, Any]]) -> list[str]:
    if not any(e["summarized"] for e in learning):
        return []
    lines = [
        "## What the library learned, per epoch",
        "",
        "Every skill the summarizer proposed: verified = the supervisor's verification "
        "(static check, re-execution reproduces the final state, optional critic); appended "
        "= the library took it; kept = in the library's API list after the epoch; used later "
        "= episodes of later epochs whose program calls it.",
        "",
        "| method | run | epoch | episodes | successes | summaries | API | from task | "
        "verified | appended | kept | used later | why not |",
        "|---|---:|---:|---:|---:|---:|---|---:|---|---|---|---:|---|",
    ]

    def yn(v: bool | None) -> str:
        return "—" if v is None else "yes" if v else "no"

    for e in learning:
        head = (
            f"| {e['method']} | {e['run']} | {e['epoch']} | {e['episodes']} | "
            f"{e['successes']} | {e['summarized']} |"
        )
        if not e["proposals"]:
            lines.append(f"{head} — | | | | | | |")
        for p in e["proposals"]:
            why = "; ".join(p["reasons"])
            lines.append(
                f"{head} `{p['api']}` | {p['index']} | {yn(p['verified'])} | "
                f"{yn(p['appended'])} | {yn(p['kept'])} | {p['used_later']} | "
                f"{_cell(why, 160) or '—'} |"
            )
            head = "| | | | | | |"
    lines.append("")
    others = [(e, o) for e in learning for o in e["no_proposal"]]
    if others:
        lines += ["Summaries without a complete proposal:", ""]
        for e, o in others[:20]:
            lines.append(
                f"- {e['method']} run {e['run']} epoch {e['epoch']} task #{o['index']}: "
                f"{_cell(o['reason'], 200) or '—'}"
            )
        if len(others) > 20:
            lines.append(f"- … and {len(others) - 20} more (results.json, `learning`)")
        lines.append("")
    return lines


def _stage_plot(path: Path, costs: dict[str, dict[str, Any]]) -> None:
    """Median (bar) and p90 (tick) seconds of each stage, one bar group per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    stages = list(dict.fromkeys(s for c in costs.values() for s in c.get("stages", {})))
    x = np.arange(len(stages))
    width = 0.8 / max(1, len(costs))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.8 * len(stages) + 3), 4.0))
    for i, (name, c) in enumerate(costs.items()):
        med = [c["stages"].get(s, {}).get("median", 0.0) for s in stages]
        p90 = [c["stages"].get(s, {}).get("p90", 0.0) for s in stages]
        off = x + (i - (len(costs) - 1) / 2) * width
        ax.bar(off, med, width, label=name)
        ax.scatter(off, p90, marker="_", color="black", s=60, zorder=3)
    ax.set_ylabel("seconds (bar: median, tick: p90)")
    ax.set_xticks(x, stages, rotation=30, ha="right")
    ax.set_title("Latency per stage")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _failure_plot(path: Path, fails: dict[str, dict[str, Any]]) -> None:
    """Failed episodes per method, stacked by the stage they ended in."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from triplebus.bench.failures import FAILURE_STAGES

    names = list(fails)
    stages = [s for s in FAILURE_STAGES if any(s in f["stages"] for f in fails.values())]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(names) + 3), 4.0))
    bottom = np.zeros(len(names))
    for st in stages:
        vals = np.array(
            [fails[n]["stages"].get(st, {}).get("count", 0) / max(1, fails[n]["episodes"])
             for n in names]
        )  # fmt: skip
        ax.bar(names, vals, bottom=bottom, label=st)
        bottom += vals
    ax.set_ylabel("share of episodes")
    ax.set_ylim(0, 1.05)
    ax.set_title("Failed episodes by stage")
    ax.tick_params(axis="x", rotation=30)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_report(out: str | Path, figures: dict[str, Any], rows: Sequence[Row]) -> Path:
    """Write `report.md` and its PNG plots into `out`; returns the Markdown path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    methods: dict[str, dict[str, Any]] = _in_run_order(figures, figures.get("methods", {}))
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
        f"- wall time of this session {figures.get('wall_time_s', 0.0):.1f} s (re-grounding "
        f"{figures.get('reground_wall_s', 0.0):.1f} s); per deployment: "
        + ", ".join(f"{k} {v:.1f} s" for k, v in figures.get("deployment_wall_s", {}).items()),
        *_header_extra(figures),
        *_code_lines(figures, rows),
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
    lines += _comparison(figures)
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
        costs = figures.get("costs") or {}
        if any(c.get("stages") for c in costs.values()):
            _stage_plot(out / "stages.png", _in_run_order(figures, costs))
            plots.append(("stages.png", "Median and p90 latency per stage"))
        fails = figures.get("failures") or {}
        if any(f.get("failed") for f in fails.values()):
            _failure_plot(out / "failures.png", _in_run_order(figures, fails))
            plots.append(("failures.png", "Where episodes fail"))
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
    lines += _cost_section(_in_run_order(figures, figures.get("costs") or {}))
    lines += _failure_section(
        _in_run_order(figures, figures.get("failures") or {}),
        _in_run_order(figures, figures.get("learning_gaps") or {}),
    )
    lines += _learning_section(figures.get("learning") or [])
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
