import sys

from triplebus.agents.simplifier import main

sys.exit(main())
