"""The offline rules planner: answers the four role requests without a model.

One grammar of instructions (`_tasks`, on the word lists of `lexicon.toml`) and one reading
of the scene (`_scene`) serve all its parts: simplify splits an instruction into minimal
tasks, solve writes the policy code for them, summarize proposes a learned API and a
demonstration from a successful episode, critique judges such a proposal. It reads only the
typed request (instruction, scene observation, minimal tasks, API docs, feedback), never a
task's reference code or goal, and answers in exactly the text format each role parses from
a model, so a rules answer passes through the same parsers:

- simplify: `{"tasks": [...], "unresolved": [...], "cannot": ""}`
- solve: a short thought, then one ```python fenced block
- summarize: `{"api": {name, signature, doc, source}, "demo": {task, thought, code}}` or
  `{"api": null, "demo": null, "reason": "..."}`
- critique: `{"accept": bool, "reason": "..."}`

`triplebus.llm` puts it behind the backend interface as `backend = "rules"`.
"""

from triplebus.planner._answer import PlannerRequest, answer

__all__ = ["PlannerRequest", "answer"]
