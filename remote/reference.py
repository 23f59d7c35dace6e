"""References the local side commands: ``reference(t) -> (q_r, qd_r)``, each (N, n)."""

from __future__ import annotations

import hashlib
import os
import stat
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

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
    what the local side models it as following.  With ``dt`` (the command
    period, s) it is what the remote receives: one command per tick, sent at
    ``t = j dt`` and evaluated there, held from its arrival (``j dt + lag``)
    until the next one arrives.  That is what the live remote follows, to the
    bit: ``reference(k dt - lag)`` is not ``reference((k - L) dt)`` in floating
    point (they differ in the last bit at a third of the ticks), and a ``lag``
    that is not a whole number of ticks is not the continuous signal's value.
    ``dt = 0`` is the continuous signal seen late.
    """

    reference: Reference
    lag: float
    dt: float = 0.0

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        if self.dt <= 0:
            return self.reference(np.maximum(t - self.lag, 0.0))
        # the newest command that has arrived by t; 1e-9 of a tick absorbs the rounding
        # of t and lag, far below the smallest tick anyone runs
        j = np.floor((t - self.lag) / self.dt + 1e-9)
        return self.reference(np.maximum(j, 0.0) * self.dt)


#: the first bytes of every Parquet file
_PARQUET_MAGIC = b"PAR1"


@dataclass(frozen=True, eq=False)
class FileReference:
    """A recorded reference: samples ``(t_k, q_r[k])`` linearly interpolated.

    Parameters
    ----------
    t : numpy.ndarray
        Sample times (s), shape (M,), finite and strictly increasing, M >= 1.
    q : numpy.ndarray
        q_r at those times (rad), shape (M, n), finite.

    Notes
    -----
    Between ``t_k <= t < t_{k+1}``, ``q_r`` is the straight line between the two
    samples and ``qd_r`` that segment's slope (rad/s), right-continuous at the
    samples.  The slope is chosen, rather than a smoothed or central difference,
    because it is the exact derivative of the ``q_r`` actually commanded: the PD's
    damping term ``kd (qd_r - qd)`` then agrees with its stiffness term, and the
    twin, which models the PD, sees the same pair.  Before ``t_0`` the first
    sample is held and after ``t_{M-1}`` the last, both with ``qd_r = 0``.

    Each output element depends only on its own time, through IEEE-exact
    elementwise operations, so evaluating a whole array or one time at a time
    gives the same bits (the live local side evaluates tick by tick, ``run``
    whole chunks).
    """

    t: np.ndarray
    q: np.ndarray

    def __post_init__(self) -> None:
        t = np.ascontiguousarray(self.t, dtype=float)
        q = np.ascontiguousarray(self.q, dtype=float)
        if q.ndim == 1:
            q = q[:, None]
        if t.ndim != 1 or q.ndim != 2 or len(t) != len(q) or len(t) == 0 or q.shape[1] == 0:
            raise ValueError(f"a file reference needs t (M,) and q (M, n) with M, n >= 1, got "
                             f"t {t.shape} and q {q.shape}")
        if not (np.isfinite(t).all() and np.isfinite(q).all()):
            raise ValueError("a file reference's t and q must be finite")
        if (np.diff(t) <= 0).any():
            raise ValueError("a file reference's t must be strictly increasing")
        # Segment j of the lookup: j = 0 before t_0, j = k + 1 on [t_k, t_{k+1}), j = M
        # after t_{M-1}.  The two held ends get a zero slope, so one expression serves all.
        m, n = q.shape
        slope = np.zeros((m + 1, n))
        slope[1:m] = np.diff(q, axis=0) / np.diff(t)[:, None]
        base = np.concatenate([[0], np.arange(m)])
        for name, v in (("t", t), ("q", q), ("_slope", slope), ("_t0", t[base]),
                        ("_q0", q[base])):
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    @property
    def n_joints(self) -> int:
        """Number of joints the file commands."""
        return self.q.shape[1]

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q_r, qd_r)`` at times ``t`` (s, shape (N,)), each (N, n) (rad, rad/s)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        j = np.searchsorted(self.t, t, side="right")
        slope = self._slope[j]
        # at a held end slope is 0 and the product is +-0: q stays the sample's bits
        return self._q0[j] + slope * (t - self._t0[j])[:, None], slope


def read_reference_file(path: str) -> FileReference:
    """Read a recorded reference: a CSV or Parquet file of ``t`` and ``q_r0, q_r1, ...``.

    Parameters
    ----------
    path : str
        The file.  Parquet is recognised by its magic bytes, anything else is
        read as CSV: a header line of column names, then one row per sample,
        comma-separated; lines starting with ``#`` are comments.

    Returns
    -------
    FileReference
        Its samples: column ``t`` (s), and joint ``j``'s q_r (rad) from column
        ``q_r{j}``, ``j = 0 .. n-1`` consecutive; other columns are ignored.

    Raises
    ------
    ValueError
        One line saying what is wrong: unreadable, not a table, no ``t``, no
        or non-consecutive ``q_r`` columns, non-numeric or missing values, NaN
        or inf, ``t`` not strictly increasing, no rows.
    """
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        raise ValueError(f"cannot read it: {e.strerror or e}") from None
    columns = _read_parquet(path) if head == _PARQUET_MAGIC else _read_csv(path)
    if "t" not in columns:
        raise ValueError(f"it has no column 't' (columns: {_names(columns)})")
    joints = sorted(int(k[3:]) for k in columns if k.startswith("q_r") and k[3:].isdigit()
                     and k[3:] == str(int(k[3:])))
    if not joints:
        raise ValueError(f"it has no joint column q_r0 (columns: {_names(columns)})")
    if joints != list(range(len(joints))):
        missing = min(set(range(joints[-1] + 1)) - set(joints))
        raise ValueError(f"it has joint columns up to q_r{joints[-1]} but no q_r{missing}")
    t = columns["t"]
    if len(t) == 0:
        raise ValueError("it has no rows")
    q = np.column_stack([columns[f"q_r{j}"] for j in joints])
    for name, v in (("t", t), *((f"q_r{j}", q[:, j]) for j in joints)):
        bad = ~np.isfinite(v)
        if bad.any():
            raise ValueError(f"column {name!r} holds {float(v[bad][0])!r} in row "
                             f"{int(bad.argmax()) + 1}; every value must be finite")
    step = np.diff(t)
    if (step <= 0).any():
        k = int((step <= 0).argmax())
        raise ValueError(f"column 't' must be strictly increasing: row {k + 2} has t = "
                         f"{float(t[k + 1])!r} after {float(t[k])!r}")
    return FileReference(t, q)


def _names(columns: dict[str, np.ndarray]) -> str:
    text = ", ".join(repr(c) for c in columns) or "none"  # repr: a name stays on one line
    return text if len(text) <= 60 else text[:57] + "..."


def _read_csv(path: str) -> dict[str, np.ndarray]:
    # numpy and not pyarrow.csv: a headless run stays free of pyarrow; loadtxt rounds
    # each decimal to the nearest double, so the CSV and a Parquet of it agree bit for bit
    try:
        with open(path, encoding="utf-8-sig") as f:
            header = f.readline()
            while header.lstrip().startswith("#"):  # comment lines, as loadtxt skips below
                header = f.readline()
            names = [c.strip().strip('"') for c in header.rstrip("\r\n").split(",")]
            if not header.strip():
                raise ValueError("it is empty: a CSV needs a header line t,q_r0,q_r1,...")
            if len(set(names)) != len(names):
                raise ValueError("its header names a column twice "
                                 f"({_names(dict.fromkeys(names))})")
            try:
                with warnings.catch_warnings():  # "no data": said below, as an error
                    warnings.simplefilter("ignore", UserWarning)
                    data = np.loadtxt(f, delimiter=",", ndmin=2, dtype=float)
            except ValueError as e:
                raise ValueError(f"not a CSV of numbers: {str(e).splitlines()[0][:120]}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"not a CSV or Parquet file (byte 0x{e.object[e.start]:02x} is not "
                         "UTF-8)") from None
    except OSError as e:
        raise ValueError(f"cannot read it: {e.strerror or e}") from None
    if data.size == 0:
        data = np.empty((0, len(names)))
    if data.shape[1] != len(names):
        raise ValueError(f"its rows have {data.shape[1]} values and its header {len(names)} names")
    return {k: data[:, i] for i, k in enumerate(names)}


def _read_parquet(path: str) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as e:
        raise ValueError(f"not a readable Parquet file: {str(e).splitlines()[0][:120]}"
                         ) from None
    out = {}
    for name in table.column_names:
        col = table.column(name)
        wanted = name == "t" or (name.startswith("q_r") and name[3:].isdigit())
        if not wanted:
            continue
        if col.null_count:
            raise ValueError(f"column {name!r} has {col.null_count} missing values")
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
            raise ValueError(f"column {name!r} is {col.type}, not numbers")
        out[name] = col.cast(pa.float64()).to_numpy()
    # every column named, for the messages, in the file's order
    return {name: out.get(name, np.empty(0)) for name in table.column_names}


_CACHE: dict[tuple[str, str], FileReference] = {}


def load_reference_file(path: str) -> FileReference:
    """:func:`read_reference_file`, read once per path and content.

    Keyed on the content's SHA-256, as the remote cache key is
    (:data:`~telerecon.remote.pipeline.FILES`), not on the modification time
    and size: a file rewritten with the same size within the file system's
    time-stamp tick (a few ms) would otherwise be served as it was before.
    """
    try:
        st = os.stat(path)
    except (OSError, ValueError) as e:  # ValueError: a NUL in the name
        raise ValueError(f"cannot read it: {getattr(e, 'strerror', None) or e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise ValueError("it is a directory, not a CSV or Parquet file")
    if not stat.S_ISREG(st.st_mode):  # a FIFO or a device would block or never end
        raise ValueError("it is not a regular file")
    try:
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as e:
        raise ValueError(f"cannot read it: {e.strerror or e}") from None
    key = (os.path.abspath(path), digest)
    ref = _CACHE.get(key)
    if ref is None:
        ref = read_reference_file(path)
        if len(_CACHE) > 16:  # a sweep over many files must not keep them all
            _CACHE.clear()
        _CACHE[key] = ref
    return ref
