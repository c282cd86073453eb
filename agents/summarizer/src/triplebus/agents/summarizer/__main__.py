import sys

from triplebus.agents.summarizer import main

sys.exit(main())
