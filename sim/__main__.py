"""``python -m sim ...`` is ``mazebot sim ...``."""

import sys

from mazebot.sim.node import cli

sys.exit(cli(sys.argv[1:]))
