"""The PDC design under its short name: the public names of :mod:`tpsmc.design.pdc`,
:mod:`tpsmc.design.lmis`, :mod:`tpsmc.design.decay` and :mod:`tpsmc.design.hull_choice`
(``from tpsmc.pdc import design_pdc``)."""

from .design import decay, hull_choice, lmis, pdc
from .design.decay import *  # noqa: F401,F403
from .design.hull_choice import *  # noqa: F401,F403
from .design.lmis import *  # noqa: F401,F403
from .design.pdc import *  # noqa: F401,F403

__all__ = [*pdc.__all__, *lmis.__all__, *decay.__all__, *hull_choice.__all__]
