"""`triplebus bench calibrate [FILE]`: check our simulator and classifiers against a task file.

The tests run on a small generated file shipped in the repo (`tests/data/ldip_fixture.json`).
What only the published LDIP1_v1 file can show is checked here, by hand, wherever that file
is at hand (it is read in place, never copied):

- every reference program executes, and reaches bit for bit the final state recorded for it
  before programs ran in policy processes (`golden/ldip1_v1_final_states.json` of the sim);
- our goals match the published goals within the success threshold on at least the share
  measured when the simulator was last calibrated (`LDIP1_MIN_MATCH_RATE`);
- the family classifier finds LDIP1's counts for the families that are unambiguous from the
  text (`LDIP1_FAMILY_COUNTS`), and the complexity levels cover every level.

A generated file (its tasks carry the generator's `family`) is held to what the generator
promises instead: its goals are our simulator's own (every one matched), and the classifier
agrees with the generator on every task that is not a combined one (combined tasks are
classified by their clauses, so a combined task may read as one of its parts). Any other
file gets the figures and the execution check only.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from triplebus.bench.levels import LEVELS, complexity

__all__ = ["LDIP1_FAMILY_COUNTS", "LDIP1_MIN_MATCH_RATE", "Check", "calibrate"]

LDIP1_FAMILY_COUNTS: dict[str, int] = {
    "open_close_reset": 4,
    "gripper_move": 24,
    "move_to_object": 26,
    "pick_up": 12,
    "place_middle": 4,
    "put_in_mug": 16,
}
"""Tasks of LDIP1_v1 per family, for the families the classifier can tell from the text."""

LDIP1_MIN_MATCH_RATE = 0.70
"""Our goals vs LDIP1_v1's published (MuJoCo) goals: 71.0 % within the success threshold when
last measured (docs/RESULTS.md, simulator fidelity); less is a regression of the simulator."""


@dataclass(frozen=True, slots=True)
class Check:
    """One calibration check: its name, whether it held, and what was measured."""

    name: str
    ok: bool
    detail: str


def calibrate(path: str | Path, *, workers: int = 2) -> dict[str, Any]:
    """Re-ground every task of `path` and check it against what the file is known to hold.

    Returns:
        ``file``, ``kind`` (``LDIP1_v1``, ``generated`` or ``other``), ``tasks``, ``ok``,
        ``checks`` (name, ok, detail), ``fidelity`` and ``families`` (classifier counts).
    """
    from triplebus.services.sim.families import classify_family
    from triplebus.services.sim.golden import golden_digests, state_digest
    from triplebus.services.sim.reground import LDIP1_ARM_DEPENDENT, reground

    path = Path(path)
    raw = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(raw, list):
        raise ValueError(f"{path}: expected a JSON list of tasks, got {type(raw).__name__}")
    golden = golden_digests(path)
    generated = bool(raw) and all(isinstance(t.get("family"), str) for t in raw)
    kind = "LDIP1_v1" if golden is not None else "generated" if generated else "other"
    chain = list(LDIP1_ARM_DEPENDENT) if kind == "LDIP1_v1" else []
    report = reground(path, workers=workers, chain=chain)
    checks = [
        Check(
            "reference programs execute",
            report.n_executed == report.n,
            f"{report.n_executed}/{report.n}",
        )
    ]
    fidelity = report.fidelity()
    classified = [classify_family(t["instruction"]) for t in raw]
    counts = Counter(classified)
    levels = {complexity(t["instruction"], t.get("code", "")).level for t in raw}
    if golden is not None:
        same = sum(
            1
            for r in report.runs
            if golden.get(r.task.index) == state_digest(r.outcome.final_state)
        )
        checks.append(
            Check(
                "final states equal to the recorded ones",
                same == len(golden) == report.n,
                f"{same}/{len(golden)}",
            )
        )
        checks.append(
            Check(
                "goals match the published ones",
                fidelity["match_rate"] >= LDIP1_MIN_MATCH_RATE,
                f"{fidelity['match_rate']:.1%} within the success threshold "
                f"(at least {LDIP1_MIN_MATCH_RATE:.0%})",
            )
        )
        wrong = {f: counts[f] for f, n in LDIP1_FAMILY_COUNTS.items() if counts[f] != n}
        checks.append(
            Check(
                "family counts",
                not wrong,
                "as published"
                if not wrong
                else f"differ: {wrong} (expected { {f: LDIP1_FAMILY_COUNTS[f] for f in wrong} })",
            )
        )
        missing = sorted(set(LEVELS) - levels)
        checks.append(
            Check(
                "every complexity level",
                not missing,
                "levels 1-7" if not missing else f"no task of level {missing}",
            )
        )
    elif kind == "generated":
        checks.append(
            Check(
                "goals are the simulator's own",
                fidelity["n"] == report.n and fidelity["match_rate"] == 1.0,
                f"{fidelity['match_rate']:.1%} of {fidelity['n']} (mean L1 "
                f"{fidelity['mean_l1']:.2g})",
            )
        )
        disagree = [
            i
            for i, (t, got) in enumerate(zip(raw, classified, strict=True))
            if t["family"] != "combined" and got != t["family"]
        ]
        checks.append(
            Check(
                "classifier agrees with the generator",
                not disagree,
                "on every task not combined" if not disagree else f"not on tasks {disagree}",
            )
        )
    return {
        "file": str(path),
        "kind": kind,
        "tasks": report.n,
        "ok": all(c.ok for c in checks),
        "checks": [asdict(c) for c in checks],
        "fidelity": fidelity,
        "families": dict(sorted(counts.items())),
        "levels": sorted(levels),
        "wall_time_s": report.wall_time_s,
    }
