"""The design layer: from an LPV model to the controller's vertex systems and gains.

The TP model transformation (:mod:`~tpsmc.design.tp`: sampling, HOSVD, core tensor,
error; the hulls of the weighting functions in :mod:`~tpsmc.design.hulls` with their
linear programs in :mod:`~tpsmc.design.lp`), the PDC design by LMIs
(:mod:`~tpsmc.design.pdc` over the LMI families of :mod:`~tpsmc.design.lmis`), the
largest decay rate a model allows (:mod:`~tpsmc.design.decay`) and the choice of the
hull by that figure (:mod:`~tpsmc.design.hull_choice`).  It imports the run-time layer
(:mod:`tpsmc.runtime`), numpy, scipy, cvxpy and HiGHS; never FMI code or the layers
above it.
"""
