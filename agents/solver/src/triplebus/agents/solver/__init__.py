"""Solver role: scene + API docs + retrieved demonstrations + minimal tasks -> policy code.

Code that the static check refuses is sent back to the model with the check's message, a
bounded number of times, before the solver answers; execution feedback (errors raised in the
simulator) comes back from the supervisor as a new `SolveRequest` with `feedback`.
"""

from triplebus.agents.solver._role import Solver, SolverConfig, main

__all__ = ["Solver", "SolverConfig", "main"]
