"""Simplifier role: instruction + scene -> explicit minimal tasks.

Implicit references are resolved to real object names and long instructions split into
templated steps; what cannot be resolved is kept verbatim in `unresolved`.
"""

from triplebus.agents.simplifier._role import Simplifier, SimplifierConfig, main

__all__ = ["Simplifier", "SimplifierConfig", "main"]
