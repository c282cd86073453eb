from __future__ import annotations

from triplebus.agents.solver import Solver
from triplebus.llm import LLMCall, LLMClient, LLMReply
from triplebus.runtime import FakeBus
from triplebus.schemas import ModelConfig, SceneObservation, SolveRequest, SolveResult


class TwoTries:
    name, model = "scripted", "two-tries"

    def __init__(self) -> None:
        self.requests: list[SolveRequest] = []

    def complete(self, call: LLMCall) -> LLMReply:
        assert isinstance(call.request, SolveRequest)
        self.requests.append(call.request)
        code = "import os\nos.system('x')" if not call.request.feedback else "pri.reset_robot()"
        return LLMReply(text=f"```python\n{code}\n```", model=self.model, backend=self.name)


def test_code_refused_by_static_check_is_regenerated_with_the_reason() -> None:
    bus, backend = FakeBus("solver"), TwoTries()
    client = LLMClient(ModelConfig(), role="solver", factory=lambda cfg: backend)  # type: ignore[arg-type,return-value]
    solver = Solver(bus, client, check_attempts=2)
    req = SolveRequest(
        header=bus.header(),
        instruction="reset",
        tasks=["reset the robot"],
        scene=SceneObservation(header=bus.header(), scene="observable"),
    )
    res = solver.handle(req)
    assert isinstance(res, SolveResult) and res.code.strip() == "pri.reset_robot()"
    assert "static check refused" in backend.requests[1].feedback
    assert "import" in backend.requests[1].feedback and backend.requests[
        1
    ].previous_code.startswith("import os")
    assert res.header.parent_id == req.header.msg_id and res.model == "scripted:two-tries"
