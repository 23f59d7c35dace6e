"""References the local side commands: ``reference(t) -> (q_r, qd_r)``, each (N, n)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: anything that maps times (N,) (s) to (q_r, qd_r), each (N, n) (rad, rad/s)
Reference = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class PaperReference:
    """The paper's reference trajectory (Section 4).

    ``q_ra = rate * t`` for ``t <= ramp_end`` and held after;
    ``q_rb = amplitude_b * sin(omega_b * t)``.  Angles in rad, t in s.
    """

    ramp_rate: float = 0.02
    ramp_end: float = 60.0
    amplitude_b: float = 0.5
    omega_b: float = 0.2

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q_r, qd_r)`` at times ``t`` (shape (N,)), each of shape (N, 2)."""
        t = np.asarray(t, dtype=float)
        ramp = t <= self.ramp_end
        q = np.empty((len(t), 2))
        qd = np.empty((len(t), 2))
        q[:, 0] = np.where(ramp, self.ramp_rate * t, self.ramp_rate * self.ramp_end)
        qd[:, 0] = np.where(ramp, self.ramp_rate, 0.0)
        q[:, 1] = self.amplitude_b * np.sin(self.omega_b * t)
        qd[:, 1] = self.amplitude_b * self.omega_b * np.cos(self.omega_b * t)
        return q, qd


@dataclass(frozen=True)
class SinesReference:
    """q_rj = offset_j + amplitude_j sin(omega_j t + phase_j), for any number of joints."""

    offset: tuple[float, ...]
    amplitude: tuple[float, ...]
    omega: tuple[float, ...]
    phase: tuple[float, ...]

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)[:, None]
        a, w, ph = (np.asarray(v, dtype=float) for v in (self.amplitude, self.omega, self.phase))
        arg = w * t + ph
        return np.asarray(self.offset) + a * np.sin(arg), a * w * np.cos(arg)


@dataclass(frozen=True)
class LaggedReference:
    """A reference seen ``lag`` seconds late, held at its start before t = lag.

    What the remote follows when commands cross a delayed forward link, and
    what the local side models it as following.
    """

    reference: Reference
    lag: float

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.reference(np.maximum(np.asarray(t, dtype=float) - self.lag, 0.0))
