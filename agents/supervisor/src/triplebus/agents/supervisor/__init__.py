"""Supervisor role: owns episodes — routes each step, enforces timeouts and retries, decides
success when a goal is known, and gates library updates behind skill verification.
"""

from triplebus.agents.supervisor._episode import (
    METHODS,
    Method,
    StageTimeouts,
    Supervisor,
    SupervisorConfig,
)
from triplebus.agents.supervisor._service import main

__all__ = ["METHODS", "Method", "StageTimeouts", "Supervisor", "SupervisorConfig", "main"]
