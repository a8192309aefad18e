"""``python -m tpsmc.export``: the same as ``tpsmc build``."""

import sys

from . import main

sys.exit(main(prog="python -m tpsmc.export"))
