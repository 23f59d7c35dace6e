"""The remote's sensors: what its drive measures of the arm, which its PD law, its SMDO and
everything it sends use; the metrics score against the true state.

Per sample ``i`` (the state before step ``i``, joint by joint)::

    q_m[i]  = Q(q[i] + n_q[i])                         Q(x) = res floor(x / res); Q = id if res = 0
    v[i]    = qd[i]                                    velocity = "true"
            = (q_m[i] - q_m[i-1]) / dt                 velocity = "difference"
            = v[i-1] + a ((q_m[i] - q_m[i-1]) / dt - v[i-1]),  a = 1 - exp(-2 pi f_c dt)
                                                       velocity = "filtered"
    qd_m[i] = v[i] + n_qd[i]

``n_q ~ N(0, q_noise^2)`` and ``n_qd ~ N(0, qd_noise^2)`` are drawn per joint per step
from a stream of their own (``[sim.seed, SENSOR_STREAM]``), both for a step at once,
so the stream does not depend on how the run is chunked nor touch the disturbance's.

Choices the spec leaves open, made as a drive would:

* **An encoder's count is truncated** (``floor``), as its counter holds it: the
  reading lags the angle by half a count on average (2.4e-5 rad at 2^17 counts per
  revolution), as on a real drive.
* **The noise is added before the quantisation** (electrical noise at the read head
  flips the last count), and the velocity noise after the velocity is formed, in
  every velocity mode.
* **The first difference** (no previous reading yet) is the known initial
  velocity ``sim.qd0``, as a drive that starts at rest knows it does; the filter
  starts there too.

Perfect sensing (every field at its default) is not run through here at all: the
plant's own loop runs, and every number is the same bit for bit as before sensors
existed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from telerecon.jit import njit

#: the second seed word of the sensors' random stream (the disturbance has none, the
#: links 0x11CC and 0xF0F0)
SENSOR_STREAM = 0x5E45
#: the velocity modes, in the order ``_sense`` numbers them
VELOCITY = ("true", "difference", "filtered")


@njit(cache=True, inline="always")
def _sense(q, qd, noise, res, mode, a, dt, last, vel, first, q_m, qd_m):  # pragma: no cover
    """One sample's measurement, joint by joint (module docstring).  ``noise`` (2, n) the
    step's standard-normal draws already scaled; ``last`` (n,) the previous reading
    and ``vel`` (n,) the previous velocity (state, updated); ``first`` whether there is
    no previous reading.  Writes ``q_m``, ``qd_m`` (n,)."""
    for j in range(q.shape[0]):
        x = q[j] + noise[0, j]
        if res > 0.0:
            x = res * math.floor(x / res)
        if mode == 0:
            v = qd[j]
        elif first:
            v = vel[j]  # sim.qd0: the known start
        else:
            d = (x - last[j]) / dt
            v = d if mode == 1 else vel[j] + a * (d - vel[j])
        last[j] = x
        vel[j] = v
        q_m[j] = x
        qd_m[j] = v + noise[1, j]


class Measured:
    """A chunk of the true state ``q``, ``qd`` and the measured ``q_m``, ``qd_m``: a
    measurement not given is the true state itself (perfect sensors), the same array,
    so it costs no memory and a copy or a file holds it once."""

    def __post_init__(self) -> None:
        if self.q_m is None:
            self.q_m = self.q
        if self.qd_m is None:
            self.qd_m = self.qd


def perfect(sensor: Any) -> bool:
    """Whether the measurements equal the true state (the plant's own loop then runs).
    ``sensor`` is a ``[sensor]`` table (:class:`telerecon.config.SensorConfig`)."""
    return (sensor.q_noise == 0 and sensor.qd_noise == 0 and sensor.resolution == 0
            and sensor.velocity == "true")


class Sensors:
    """The sensors as a stage with explicit state: the last reading, the velocity held,
    the random stream.  ``model`` is a ``[sensor]`` table
    (:class:`telerecon.config.SensorConfig`: q_noise, qd_noise, resolution, velocity,
    velocity_cutoff).  :meth:`noise` draws a chunk's noise; the compiled plant loop
    calls ``_sense`` per step with :attr:`state`."""

    def __init__(self, model: Any, n: int, dt: float, qd0, rng: np.random.Generator) -> None:
        if model.velocity not in VELOCITY:
            raise ValueError(f"sensor.velocity is one of {VELOCITY}, not {model.velocity!r}")
        self.model = model
        self.n = n
        self.dt = float(dt)
        self.mode = VELOCITY.index(model.velocity)
        self.a = (1.0 - math.exp(-2.0 * math.pi * model.velocity_cutoff * dt)
                  if model.velocity == "filtered" else 0.0)
        self.rng = rng
        self.last = np.zeros(n)
        self.vel = np.asarray(qd0, dtype=float).copy()
        self.first = np.ones(1, dtype=np.bool_)

    def noise(self, N: int) -> np.ndarray:
        """(N, 2, n): each step's angle and velocity noise (rad, rad/s), in step order."""
        m = self.model
        if m.q_noise == 0 and m.qd_noise == 0:
            return np.zeros((N, 2, self.n))
        z = self.rng.standard_normal(size=(N, 2, self.n))
        z[:, 0] *= m.q_noise
        z[:, 1] *= m.qd_noise
        return z
