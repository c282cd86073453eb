import sys

from triplebus.agents.supervisor import main

sys.exit(main())
