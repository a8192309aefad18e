"""tpsmc: TP model based adaptive (integral) sliding-mode control as FMI units.

Implements Zhao, Sun, Li, "Tensor Product Model Transformation Based Adaptive
Integral-Sliding Mode Controller: Equivalent Control Method", The Scientific
World Journal 2013, 726963.

The package import is light on purpose (numpy only): the controller and plant
FMUs bundle the runtime modules (:mod:`tpsmc.runtime.tp_model`, :mod:`tpsmc.runtime.control`,
:mod:`tpsmc.runtime.integrate`) and run where only numpy is installed.  The design
modules (:mod:`tpsmc.design.pdc` needs cvxpy) are imported on use.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
