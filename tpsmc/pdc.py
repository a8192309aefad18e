"""The PDC design under its short name: the public names of :mod:`tpsmc.design.pdc`,
:mod:`tpsmc.design.decay` and :mod:`tpsmc.design.hull_choice`
(``from tpsmc.pdc import design_pdc``)."""

from .design.pdc import *  # noqa: F401,F403
from .design.pdc import __all__  # noqa: F401
