"""``python -m tpsmc``: the ``tpsmc`` command line (:mod:`tpsmc.cli`)."""

import sys

from .cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
