"""`python -m triplebus.services.llm`: the `triplebus-llm` process."""

from __future__ import annotations

import sys

from triplebus.services.llm import main

if __name__ == "__main__":
    sys.exit(main())
