"""A constant-delay link from the remote to the local side.

At step ``i`` the local side receives the remote sample sent at step
``i - D`` (``D = d / dt``).  Before the first sample arrives (``i < D``) there
is nothing: the output is zero and ``valid`` is False there, which is what the
observers read as "no sample yet" (the spec's r_d = 0, etahat_d = 0).

The channel is a stage with its own state, the last ``D`` samples in flight,
so chunks of any size give the same output as one large chunk.  It shifts
whole samples and does not interpolate; a delay that is not a multiple of the
step is rejected.
"""

from __future__ import annotations

import numpy as np


def delay_steps(delay: float, dt: float) -> int:
    """``delay / dt`` as a whole number of steps; ValueError if it is not one."""
    if not np.isfinite(delay) or delay < 0:
        raise ValueError(f"delay must be a non-negative number of seconds, got {delay!r}")
    steps = round(delay / dt)
    if abs(delay / dt - steps) > 1e-6:
        raise ValueError(f"delay {delay} s is not a multiple of the step {dt} s")
    return steps


class ConstantDelay:
    """Delay named arrays of samples by a fixed number of steps.

    Parameters
    ----------
    steps : int
        Delay in samples (``d / dt``).
    """

    def __init__(self, steps: int) -> None:
        if steps < 0:
            raise ValueError("delay steps must be non-negative")
        self.steps = int(steps)
        self._in_flight: dict[str, np.ndarray] | None = None
        self._sent = 0  # samples sent so far

    @property
    def sent(self) -> int:
        """Samples sent so far."""
        return self._sent

    def link_stats(self, dt: float) -> dict:
        """``metrics.link``: what the link did so far (nothing is lost on this link)."""
        sent, D = self._sent, self.steps
        return {"sent": sent, "delivered": max(0, sent - D), "lost": 0,
                "in_flight": min(sent, D), "duplicated": 0,
                "reordered": 0, "max_age_s": round(D * dt, 9) if sent > D else 0.0}

    def step(self, samples: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Send a chunk of samples; return what arrives over the same steps.

        Every array in ``samples`` has the chunk length as its first axis.  The
        result has the same keys, delayed, plus ``valid`` (bool, (N,)): False
        where nothing has arrived yet, and ``age`` (int, (N,)): how many steps
        old the sample is (D here; 0 where there is none).
        """
        n = len(next(iter(samples.values())))
        if self._in_flight is None:
            self._in_flight = {k: np.zeros((self.steps, *v.shape[1:])) for k, v in samples.items()}
        out = {}
        D = self.steps
        for key, v in samples.items():
            held = self._in_flight[key]
            if n >= D:  # the usual case: what was in flight, then the chunk shifted by D
                o = np.empty((n, *v.shape[1:]))
                o[:D] = held
                o[D:] = v[: n - D]
                self._in_flight[key] = v[n - D:].copy()
            else:
                stream = np.concatenate([held, v])
                o, self._in_flight[key] = stream[:n], stream[n:]
            out[key] = o
        idx = self._sent + np.arange(n)
        out["valid"] = idx >= self.steps
        out["age"] = np.where(out["valid"], self.steps, 0).astype(np.int64)
        self._sent += n
        return out
