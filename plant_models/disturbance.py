"""Counter-based disturbance generator (docs/method.md, section 1).

The disturbance of the paper's plant is

    w(t) = w_offset + w_amplitude * eta_j,   j = floor(t / w_hold),

held constant on ``[j*w_hold, (j+1)*w_hold)``.  ``eta_j`` is a pure function of
``(seed, j)`` so that a result never depends on the communication step, on the
co-simulation master, or on how often a state was saved and restored.

Exact formula (reproducible bit for bit in C with ``uint64_t`` arithmetic)::

    z   = seed + (j + 1) * 0x9E3779B97F4A7C15          (mod 2**64)
    z   = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9         (mod 2**64)
    z   = (z ^ (z >> 27)) * 0x94D049BB133111EB         (mod 2**64)
    z   =  z ^ (z >> 31)
    xi  = (z >> 11) * 2**-53                           in [0, 1)
    eta = 2 * xi - 1                                   in [-1, 1)

i.e. ``xi`` is the ``(j+1)``-th output of Vigna's SplitMix64 generator started
from state ``seed``; ``seed`` is a 64-bit integer (signed or unsigned: a negative seed is
its two's complement, as C's conversion to ``uint64_t`` takes it; others are refused, not
wrapped) and ``j`` must be >= 0.  A plant's ``w_seed`` is narrower: the plant FMU carries
it as a 32-bit FMI Integer, and the plant parameters refuse what the FMU refuses.
"""

from __future__ import annotations

import math

__all__ = ["splitmix64", "uniform01", "eta", "Disturbance", "ChannelDisturbances"]

_MASK = 0xFFFFFFFFFFFFFFFF
_GOLDEN = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB
_TWO_M53 = 2.0 ** -53


def splitmix64(seed: int, j: int) -> int:
    """Return the ``(j+1)``-th SplitMix64 output for state ``seed`` (a 64-bit int)."""
    if j < 0:
        raise ValueError(f"disturbance index j must be >= 0, got {j}")
    z = (seed + (j + 1) * _GOLDEN) & _MASK
    z = ((z ^ (z >> 30)) * _M1) & _MASK
    z = ((z ^ (z >> 27)) * _M2) & _MASK
    return z ^ (z >> 31)


def uniform01(seed: int, j: int) -> float:
    """``xi_j`` uniform on [0, 1): the top 53 bits of :func:`splitmix64`."""
    return (splitmix64(seed, j) >> 11) * _TWO_M53


def eta(seed: int, j: int) -> float:
    """``eta_j`` uniform on [-1, 1)."""
    return 2.0 * uniform01(seed, j) - 1.0


class Disturbance:
    """Piecewise-constant random disturbance ``w(t)``.

    Parameters
    ----------
    offset, amplitude : float
        ``w = offset + amplitude * eta_j``; defaults of the paper's plant are
        0.05 and 0.05, so that ``w = 0.1 * xi`` with ``xi`` uniform on [0, 1).
    hold : float
        Hold time of each random value in seconds (> 0).
    seed : int
        Generator key, ``-2**63 <= seed < 2**64`` (a negative seed is its two's
        complement).

    Notes
    -----
    Integrators sample ``w`` at the midpoint of each internal step; with an
    internal step that divides ``hold`` the midpoint lies strictly inside one
    hold interval, so the rounding of ``t / hold`` cannot pick a neighbour.
    A one-value cache makes repeated queries inside one hold interval cheap.
    """

    __slots__ = ("offset", "amplitude", "hold", "seed", "_j", "_w")

    def __init__(self, offset: float, amplitude: float, hold: float, seed: int):
        for name, value in (("w_offset", offset), ("w_amplitude", amplitude), ("w_hold", hold)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        if hold <= 0.0:
            raise ValueError(f"w_hold must be > 0 s, got {hold!r}")
        if amplitude < 0.0:
            raise ValueError(f"w_amplitude must be >= 0, got {amplitude!r}")
        if isinstance(seed, bool) or (isinstance(seed, float) and not (
                math.isfinite(seed) and seed.is_integer())) or int(seed) != seed:
            raise ValueError(f"w_seed must be an integer, got {seed!r}")
        if not -2**63 <= int(seed) <= _MASK:
            raise ValueError(f"w_seed (an integer of {int(seed).bit_length()} bits) must be a "
                             f"64-bit integer, -2**63 <= w_seed < 2**64 (the generator's state)")
        self.offset = float(offset)
        self.amplitude = float(amplitude)
        self.hold = float(hold)
        self.seed = int(seed) & _MASK
        self._j = -1
        self._w = 0.0

    def index(self, t: float) -> int:
        """Hold-interval index ``j = floor(t / hold)`` of time ``t >= 0``."""
        if t < 0.0:
            raise ValueError(f"disturbance time must be >= 0 s, got {t!r}")
        return int(math.floor(t / self.hold))

    def value_at_index(self, j: int) -> float:
        if j != self._j:
            self._w = self.offset + self.amplitude * eta(self.seed, j)
            self._j = j
        return self._w

    def __call__(self, t: float) -> float:
        """``w(t)``."""
        return self.value_at_index(self.index(t))


class ChannelDisturbances:
    """The disturbances of a plant with ``m > 1`` input channels: one :class:`Disturbance`
    per channel, each with its own offset, amplitude, hold time and seed;
    ``w(t) = (w_1(t), ..., w_m(t))``.

    Parameters
    ----------
    offsets, amplitudes, holds, seeds : sequences of m values
        The settings of the channels, in channel order (see :class:`Disturbance`).
    """

    __slots__ = ("channels",)

    def __init__(self, offsets, amplitudes, holds, seeds):
        settings = [tuple(v) for v in (offsets, amplitudes, holds, seeds)]
        m = len(settings[0])
        if m < 1 or any(len(v) != m for v in settings):
            raise ValueError(f"the disturbance settings of the channels must all have the same "
                             f"length m >= 1, got {[len(v) for v in settings]}")
        self.channels = tuple(Disturbance(*c) for c in zip(*settings))

    def __len__(self) -> int:
        return len(self.channels)

    def __call__(self, t: float) -> tuple:
        """``(w_1(t), ..., w_m(t))``."""
        return tuple(d(t) for d in self.channels)
