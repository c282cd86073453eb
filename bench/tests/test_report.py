"""Report writing: Markdown with real PNG plots."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
from triplebus.bench.metrics import Row, summary_table
from triplebus.bench.report import write_report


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
