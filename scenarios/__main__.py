"""``python -m scenarios`` is the ``telerecon`` command line."""

import sys

from scenarios.cli import main

sys.exit(main())
