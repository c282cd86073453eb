"""Report writing: Markdown with real PNG plots."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
from triplebus.bench.metrics import Learning, Row, Usage, summary_table
from triplebus.bench.report import write_report
from triplebus.bench.runner import analyse


def _rows() -> list[Row]:
    out = []
    for method in ("triple-s", "cfr"):
        for epoch in (0, 1):
            for i, (fam, level, err) in enumerate(
                [("pick_up", 1, 0.0), ("combined", 6, 0.3), ("stack_on_mug", 7, 0.01)]
            ):
                e = err if method == "triple-s" else err + 0.05
                out.append(
                    Row(
                        method=method,
                        run=0,
                        epoch=epoch,
                        index=i,
                        instruction=f"task {i}",
                        family=fam,
                        level=level,
                        outcome="x",
                        executed=True,
                        err=e,
                        success=e < 0.05,
                        err_published=e,
                        success_published=e < 0.05,
                    )
                )
    return out


def test_report_has_markdown_and_real_pngs(tmp_path: Path) -> None:
    rows = _rows()
    figures = summary_table(rows)
    figures.update(
        {
            "file": "/x/suite.json",
            "tasks": 3,
            "episodes": len(rows),
            "options": {"runs": 1, "epochs": 1, "library_mode": "append", "workers": 1},
            "library": [
                {
                    "method": "triple-s",
                    "run": 0,
                    "epoch": 0,
                    "version": 3,
                    "n_demos": 30,
                    "n_apis": 11,
                    "learned": ["stack_it"],
                }
            ],
        }
    )
    md = write_report(tmp_path, figures, rows)
    text = md.read_text(encoding="utf-8")
    assert "| triple-s |" in text and "| cfr |" in text
    assert "stack_it" in text and "rules" in text
    for png in ("by_level.png", "by_family.png", "methods.png", "epochs.png"):
        path = tmp_path / png
        assert f"]({png})" in text
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = mpimg.imread(path)
        assert img.shape[0] > 100 and img.shape[1] > 100
        assert img.std() > 0.01  # something is drawn


SEVEN = ["triple-s", "cfr", "fltrnn", "voyager", "no-simplifier", "no-summarizer", "no-feedback"]


def _episode_rows() -> list[Row]:
    """Two tasks per level 1-3 for each of the seven methods; every method but triple-s fails
    the level-3 tasks in a stage of its own; with stage times and model calls."""
    failures = {
        "cfr": ("error", "solve: solver/solver-0 answered LLMMalformedResponse: no block"),
        "fltrnn": ("error", "runtime_error (line 2): ZeroDivisionError: division by zero"),
        "voyager": ("error", "syntax (line 1): syntax error: '(' was never closed"),
        "no-simplifier": ("failure", ""),
        "no-summarizer": ("timeout", "episode exceeded 180.0 s before solve"),
        "no-feedback": ("error", "unknown_object (line 1): unknown object 'x' in pri.grab; v"),
    }
    rows = []
    for m in SEVEN:
        for i, level in enumerate([1, 1, 2, 2, 3, 3]):
            outcome, error = "success", ""
            if level == 3 and m in failures:
                outcome, error = failures[m]
            ok = outcome == "success"
            rows.append(
                Row(
                    method=m,
                    run=0,
                    epoch=0,
                    index=i,
                    instruction=f"do thing {i}",
                    family="pick_up",
                    level=level,
                    outcome=outcome,
                    executed=outcome in ("success", "failure"),
                    err=0.0 if ok else 0.4,
                    success=ok,
                    attempts=3 if m == "voyager" else 1,
                    wall_s=20.0 + i,
                    llm_s=9.0,
                    code="pri.grab('red_block')\n",
                    error=error,
                    stage_s={"simplify": 3.0, "solve": 10.0 + i, "execute": 0.5, "total": 14.0 + i},
                    llm={
                        "solve": Usage(
                            calls=1, latency_s=9.0, prompt_tokens=1500, completion_tokens=90
                        )
                    },
                    learning=Learning(proposed="grab_it", verified=True)
                    if (m, i) == ("triple-s", 0)
                    else None,
                    learned=["grab_it"] if (m, i) == ("triple-s", 0) else [],
                )
            )
    return rows


def test_report_of_a_seven_method_comparison(tmp_path: Path) -> None:
    rows = _episode_rows()
    libs = [{"method": "triple-s", "run": 0, "epoch": 0, "version": 2, "n_demos": 35,
             "n_apis": 9, "apis": ["grab_it"], "new": ["grab_it"]}]  # fmt: skip
    figures = analyse(rows, libs)
    figures.update(
        {
            "file": "/x/LDIP1_v1.json",
            "tasks": 6,
            "episodes": len(rows),
            "planned_episodes": 2 * len(rows),
            "complete": False,
            "interrupted": True,
            "options": {"methods": SEVEN, "runs": 1, "epochs": 0, "workers": 1},
            "subset": {
                "how": "stratified: 2 task(s) from each of levels 1, 2, 3 (6 tasks), seed 15",
                "by_level": {"1": [0, 1], "2": [2, 3], "3": [4, 5]},
            },
            "library": libs,
        }
    )
    text = write_report(tmp_path, figures, rows).read_text(encoding="utf-8")
    assert "indices (0-based) by level: level 1: 0, 1; level 2: 2, 3; level 3: 4, 5" in text
    assert "episodes 42 of 84 planned: **incomplete** (interrupted" in text
    # One table of the seven methods, in the order they were asked for, with SR per level.
    table = text[text.index("## Methods compared") :].split("\n\n")[2].splitlines()
    assert table[0] == "| method | n | SR | Err | ESR | L1 (n=2) | L2 (n=2) | L3 (n=2) |"
    assert [line.split(" | ")[0].lstrip("| ") for line in table[2:]] == SEVEN
    assert table[2] == ("| triple-s | 6 | 100.0% | 0.0000 | 100.0% | 100.0% | 100.0% | 100.0% |")
    assert table[3].startswith("| cfr | 6 | 66.7% | 0.1333 | 100.0% | 100.0% | 100.0% | 0.0% |")
    # Costs per stage and per role.
    assert "| triple-s | 6 | 22.5 | 24.5 | 16.5 | 9.0 |" in text
    assert (
        "| triple-s | solver | 6 | 1.00 | 9.0 | 9.0, 9.0 | 9000 | 540 | 1500 | 90 | 10.0 |" in text
    )
    # Where each method fails, with an example of each stage.
    fails = text[text.index("## Where episodes fail") :]
    head = "| method | episodes | failed | timeout | code | execution | feedback exhausted |"
    assert fails.splitlines()[4].startswith(head)
    rows_of = [line.split(" | ")[0].lstrip("| ") for line in fails.splitlines()[6:13]]
    assert rows_of == SEVEN
    assert "| cfr | 6 | 2 | 0 | 2 | 0 | 0 | 0 |" in fails
    assert "| voyager | 6 | 2 | 0 | 0 | 0 | 2 | 0 |" in fails
    assert "\"do thing 4\": err 0.400 — code `pri.grab('red_block')`" in fails
    assert "**feedback exhausted** (2; code: syntax 2)" in fails
    assert '#4 (epoch 0, 1 attempt(s)) "do thing 4": runtime_error (line 2)' in fails
    # The library: what was proposed, verified, appended and kept.
    learned = text[text.index("## What the library learned") :]
    assert "| triple-s | 0 | 0 | 6 | 6 | 1 | `grab_it` | 0 | yes | yes | yes | 0 | — |" in learned
    for png in ("stages.png", "failures.png", "by_level.png", "methods.png"):
        assert f"]({png})" in text
        img = mpimg.imread(tmp_path / png)
        assert img.shape[0] > 100 and img.std() > 0.01


def test_report_names_the_code_of_each_session(tmp_path: Path) -> None:
    # A run resumed across commits: its report says which code ran which episodes.
    rows = _rows()
    for r in rows:
        r.session = "s1" if r.method == "triple-s" else ("s3" if r.index == 0 else "s2")
    figures = summary_table(rows)
    figures.update(
        {
            "file": "/x/suite.json",
            "tasks": 3,
            "episodes": len(rows),
            "options": {"runs": 1, "epochs": 1, "workers": 1},
            "sessions": [
                {"session": "s1"},  # written before sessions recorded their code
                {"session": "s2", "code": {"version": "0.1.0", "commit": "ab" * 20}},
                {
                    "session": "s3",
                    "code": {"version": "0.1.0", "commit": "cd" * 20, "dirty": True},
                },
            ],
        }
    )
    text = write_report(tmp_path, figures, rows).read_text(encoding="utf-8")
    line = next(x for x in text.splitlines() if x.startswith("- code that ran the episodes"))
    assert line == (
        "- code that ran the episodes: not recorded: triple-s 6; `ababababab`: cfr 4; "
        "`cdcdcdcdcd` with local changes: cfr 2"
    )
