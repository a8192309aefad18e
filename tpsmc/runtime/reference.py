"""Reference trajectories ``xd(t)`` for tracking (conventional surface)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["HarmonicReference"]


@dataclass(frozen=True)
class HarmonicReference:
    """``xd_i(t) = offset_i + sin_i sin(omega t) + cos_i cos(omega t)``.

    The paper's TPASMC reference ``xd = [sin t, cos t, -sin t]`` is
    ``sin = (1, 0, -1)``, ``cos = (0, 1, 0)``, ``omega = 1``.
    """

    sin: tuple
    cos: tuple
    omega: float = 1.0
    offset: tuple | None = None

    def __post_init__(self):
        s = tuple(float(v) for v in self.sin)
        c = tuple(float(v) for v in self.cos)
        if len(s) != len(c):
            raise ValueError(f"reference sin and cos must have the same length, got {len(s)} and {len(c)}")
        o = tuple(0.0 for _ in s) if self.offset is None else tuple(float(v) for v in self.offset)
        if len(o) != len(s):
            raise ValueError(f"reference offset must have {len(s)} entries, got {len(o)}")
        if not all(math.isfinite(v) for v in (*s, *c, *o, self.omega)):
            raise ValueError("reference coefficients must be finite")
        object.__setattr__(self, "sin", s)
        object.__setattr__(self, "cos", c)
        object.__setattr__(self, "offset", o)
        object.__setattr__(self, "omega", float(self.omega))

    def __call__(self, t: float) -> np.ndarray:
        st, ct = math.sin(self.omega * t), math.cos(self.omega * t)
        return np.array([o + a * st + b * ct for o, a, b in zip(self.offset, self.sin, self.cos)])

    def to_dict(self) -> dict:
        return {"type": "harmonic", "sin": list(self.sin), "cos": list(self.cos),
                "omega": self.omega, "offset": list(self.offset)}
