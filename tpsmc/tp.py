"""The TP model transformation under its short name: the public names of
:mod:`tpsmc.design.tp` (``from tpsmc.tp import tp_transform``)."""

from .design.tp import *  # noqa: F401,F403
from .design.tp import __all__  # noqa: F401
