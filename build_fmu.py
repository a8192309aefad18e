"""Build the TPSMC controller and plant FMUs: ``python build_fmu.py --help``.

A thin wrapper of :func:`tpsmc.cli.build.main` (the same as ``tpsmc build``).
Default: scenario fig34, written to build/fmus/fig34/.  See docs/fmus.md.
"""

import sys

from tpsmc.cli.build import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main(prog="build_fmu.py"))
