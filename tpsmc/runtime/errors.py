"""Exception hierarchy of tpsmc: a few domain errors over the built-ins."""

__all__ = [
    "TPSMCError", "DimensionError", "DomainError", "InfeasibleDesignError",
    "ControllerError", "SlidingSurfaceError", "PlantDivergedError",
]


class TPSMCError(Exception):
    """Base class of all tpsmc errors."""


class DimensionError(TPSMCError, ValueError):
    """An array has the wrong shape or size."""


class DomainError(TPSMCError, ValueError):
    """A value lies outside the domain where it is defined."""


class ControllerError(TPSMCError, ValueError):
    """The controller cannot produce a valid control signal."""


class SlidingSurfaceError(ControllerError):
    """C B(p) is not invertible (Assumption 2 of the paper is violated)."""


class ControllerDivergedError(ControllerError):
    """The controller's memory (the adaptive gain, the integral term) became non-finite."""


class PlantDivergedError(TPSMCError, ArithmeticError):
    """The plant state became non-finite or left the admissible range."""


class InfeasibleDesignError(TPSMCError, ValueError):
    """The PDC design LMIs have no (verified) solution.

    Attributes
    ----------
    family : str or None
        The constraint family that failed: ``"decay"`` (Theorem 2) or
        ``"input"`` (Theorem 3) or ``"damping"`` (the optional pole region).
    suggestion : str or None
        What to relax, e.g. ``"lower alpha"``.
    """

    def __init__(self, message: str, *, family: str | None = None,
                 suggestion: str | None = None):
        super().__init__(message)
        self.family = family
        self.suggestion = suggestion


class ModelError(TPSMCError, ValueError):
    """An LPV model returned unusable values: non-finite entries, or entries that
    contradict its dependency mask."""


__all__.append("ModelError")


def is_divergence(exc: BaseException | None) -> bool:
    """True for the errors that mean the closed loop diverged: it left the region where it
    is defined (a scheduling variable outside the TP domain: :class:`DomainError`), the
    plant state or the controller memory became non-finite (:class:`PlantDivergedError`,
    :class:`ControllerDivergedError`, any ``ArithmeticError``).  The one classification of
    the library's errors; the FMUs log such errors in the category
    :data:`tpsmc.runtime.variables.LOG_DIVERGED`."""
    return isinstance(exc, (DomainError, PlantDivergedError, ControllerDivergedError,
                            ArithmeticError))


__all__ += ["ControllerDivergedError", "is_divergence"]


#: Longest echo of user input in a message (:func:`shown`, :func:`clipped`).
SHOWN_LIMIT = 60


def clipped(text: str, limit: int = SHOWN_LIMIT, length: int | None = None) -> str:
    """``text`` cut in the middle when it is longer than ``limit`` characters:
    ``"first...last (N characters)"``, so that a message that echoes an input stays one
    short line however long the input is; ``length`` is the N to report (default the
    length of ``text``)."""
    text = str(text)
    if len(text) <= limit:
        return text
    half = max(1, (limit - 4) // 2)
    n = len(text) if length is None else length
    return f"{text[:half]}...{text[-half:]} ({n} characters)"


def shown(value, limit: int = SHOWN_LIMIT) -> str:
    """``repr(value)`` as a message shows it, :func:`clipped` (control characters and
    newlines are escaped by ``repr``); a cut string reports its own length.  The one
    echo of a user's value in tpsmc's and plant_models' messages."""
    try:
        text = repr(value)
    except RecursionError:  # a structure nested too deeply to print
        text = f"<{type(value).__name__} nested too deeply to show>"
    return clipped(text, limit, len(value) if isinstance(value, str) else None)


__all__ += ["SHOWN_LIMIT", "clipped", "shown"]
