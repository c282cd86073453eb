"""`python -m triplebus.services.sim exec|reground|bench sim ...` (same as `triplebus sim ...`)."""

import sys

from triplebus.services.sim.cli import main

sys.exit(main())
