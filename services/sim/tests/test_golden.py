"""Isolating programs changed nothing they compute: LDIP1_v1's reference programs reach exactly
the final states recorded before the policy process existed, and `bench sim` says so."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from triplebus.services.sim import SandboxPool, cli
from triplebus.services.sim._bench import golden_digests, state_digest
from triplebus.services.sim.reground import reground


@pytest.mark.slow
def test_every_reference_program_reaches_its_recorded_final_state(ldip_file: Path) -> None:
    golden = golden_digests(ldip_file)
    assert golden is not None and len(golden) == 224
    with SandboxPool(2) as pool:
        report = reground(ldip_file, pool=pool)
    assert report.n_executed == 224
    differing = [
        r.task.index
        for r in report.runs
        if state_digest(r.outcome.final_state) != golden[r.task.index]
    ]
    assert differing == []


def test_golden_digests_apply_only_to_their_task_file(tmp_path: Path) -> None:
    other = tmp_path / "other.json"
    other.write_text("[]")
    assert golden_digests(other) is None


@pytest.mark.slow
def test_bench_sim_reports_isolation_costs_and_golden_states(
    ldip_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["bench", "sim", "--file", str(ldip_file), "--limit", "3", "--workers", "1",
                     "--json"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["golden_states"] == {"recorded": 3, "same": 3}
    iso = out["isolation"]
    assert iso["isolation"].startswith("namespaces (")
    assert 0 < iso["program_ms_p50"] <= iso["program_ms_p95"]
    assert iso["call_ms"] > 0 and iso["call_direct_ms"] > 0
