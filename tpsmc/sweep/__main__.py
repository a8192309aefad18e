"""``python -m tpsmc.sweep STUDY.toml``: see :func:`tpsmc.sweep.cli.main`."""

import sys

from .cli import main

__all__ = []

if __name__ == "__main__":
    sys.exit(main(prog="python -m tpsmc.sweep"))
