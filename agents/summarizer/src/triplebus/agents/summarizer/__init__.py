"""Summarizer role: successful code + minimal tasks -> a new higher-level API (built only from
existing APIs) and a demonstration using it. Also answers critic requests, the optional
second opinion the supervisor asks for before a skill enters the library.
"""

from triplebus.agents.summarizer._role import Summarizer, SummarizerConfig, main

__all__ = ["Summarizer", "SummarizerConfig", "main"]
