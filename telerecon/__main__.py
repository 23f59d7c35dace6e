"""``python -m telerecon`` is the ``telerecon`` command line."""

import sys

from telerecon.cli import main

sys.exit(main())
