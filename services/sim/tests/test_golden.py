"""Reference programs reach the final states recorded for them, and `bench sim` says whether a
file has recorded states.

The tests run on the generated file shipped in the repo, whose goals are the final states our
simulator reached when it was written. LDIP1_v1's reference programs against the digests
recorded before the policy process existed (`golden/ldip1_v1_final_states.json`) are checked
by `triplebus bench calibrate` where that file is at hand (docs/DEVELOPING.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from triplebus.policy.scoring import state_error
from triplebus.services.sim import SandboxPool, cli
from triplebus.services.sim.golden import golden_digests
from triplebus.services.sim.reground import reground


@pytest.mark.slow
def test_every_reference_program_reaches_its_recorded_final_state(ldip_file: Path) -> None:
    with SandboxPool(2) as pool:
        report = reground(ldip_file, pool=pool)
    assert report.n_executed == report.n == 20
    differing = [
        r.task.index
        for r in report.runs
        if r.outcome.final_state is None
        or r.task.goal is None
        or state_error(r.outcome.final_state, r.task.goal) > 1e-9
    ]
    assert differing == []


def test_golden_digests_apply_only_to_their_task_file(ldip_file: Path, tmp_path: Path) -> None:
    other = tmp_path / "other.json"
    other.write_text("[]")
    assert golden_digests(other) is None
    assert golden_digests(ldip_file) is None


@pytest.mark.slow
def test_bench_sim_reports_isolation_costs(
    ldip_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["bench", "sim", "--file", str(ldip_file), "--limit", "3", "--workers", "1",
                     "--json"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["tasks"] == 3 and out["workers_1"]["executed"] == 3
    assert "golden_states" not in out  # no final states are recorded for this file
    iso = out["isolation"]
    assert iso["isolation"].startswith("namespaces (")
    assert 0 < iso["program_ms_p50"] <= iso["program_ms_p95"]
    assert iso["call_ms"] > 0 and iso["call_direct_ms"] > 0
