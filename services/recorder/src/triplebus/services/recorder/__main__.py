"""`python -m triplebus.services.recorder --config FILE.toml` (same as `triplebus-recorder`)."""

import sys

from triplebus.services.recorder import main

sys.exit(main())
