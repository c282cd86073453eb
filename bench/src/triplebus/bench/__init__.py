"""triplebus benchmarks: LDIP-format task suites (loader with re-grounded goals, generator),
the full-pipeline runner behind `triplebus bench ldip`, metrics, complexity levels, reports.

Only the light modules are imported here; the runner, the generator and the report load the
simulator, the deployment and matplotlib when they are used.
"""

from __future__ import annotations

from triplebus.bench.levels import LEVELS, Complexity, api_call_count, complexity, implicit_terms
from triplebus.bench.metrics import Row, Stat, by_group, mean_std, summarize, summary_table

__all__ = [
    "LEVELS",
    "Complexity",
    "Row",
    "Stat",
    "api_call_count",
    "by_group",
    "complexity",
    "implicit_terms",
    "mean_std",
    "summarize",
    "summary_table",
]
