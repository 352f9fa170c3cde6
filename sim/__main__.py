"""``python -m sim ...`` is ``mazebot sim ...``."""

import sys

from sim.node import cli

sys.exit(cli(sys.argv[1:]))
