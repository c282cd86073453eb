import sys

from triplebus.cli import main

sys.exit(main())
