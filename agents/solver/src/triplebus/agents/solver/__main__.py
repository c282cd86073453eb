import sys

from triplebus.agents.solver import main

sys.exit(main())
