"""No dead keys: every key builder of `triplebus.schemas.topics` is called by the code of some
package other than schemas (tests do not count). A key nobody publishes on or subscribes to
misleads whoever reads the layout; `task/submit`, `scene/<instance>` and `camera/<instance>`
were such keys and were removed."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

from triplebus.schemas import topics

REPO = Path(__file__).resolve().parents[2]


def _package_sources() -> str:
    texts = []
    for path in REPO.glob("*/**/src/triplebus/**/*.py"):
        rel = path.relative_to(REPO).parts
        if rel[0] in ("schemas", ".venv") or "tests" in rel:
            continue
        texts.append(path.read_text())
    return "\n".join(texts)


def test_every_key_builder_is_used_by_some_package() -> None:
    builders = [
        name
        for name in topics.__all__
        if inspect.isfunction(getattr(topics, name))
        and name not in ("parse_key", "type_for_key")  # readers of keys, not keys
    ]
    assert "library_update" in builders and "rpc_request" in builders
    code = _package_sources()
    unused = [n for n in builders if not re.search(rf"\btopics\.{n}\(", code)]
    assert unused == [], f"key builders no package calls: {unused}"
