"""Declarative scenario configs: TOML presets validated into dataclasses.

A preset is a TOML file whose tables mirror the dataclasses below
(``[sim]``, ``[controller]``, ``[smdo]``, ...).  Every field has a default, so a
preset only states what differs.  ``--set key=value`` overrides any field by
its dotted key (``channel.delay=1``); values are parsed as TOML, and a bare word
is taken as a string (``smdo.variant=k_scaled``).  ``[local]`` and the link tables
``[channel]`` and ``[channel.forward]`` are assembled from the keys that each built-in
method and each link model declares beside its code (``local/stages/``,
``channel/links/``), with their checks.

A preset may also carry a ``[cases]`` table, ``"dotted.key" = [v1, v2, ...]``:
the scenario then runs once per value (the Cartesian product when several
keys are given), e.g. the paper's Fig. 8 at d = 1, 2, 3 s.

Every problem is a :class:`ConfigError` with a one-line message; the command
line turns it into exit status 2.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import itertools
import math
import os
import tomllib
import types
import typing
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any, Literal

from telerecon.channel.links import ChannelConfig, validate_channel
from telerecon.channel.links import ForwardConfig as ForwardConfig
from telerecon.channel.links import LinkConfig as LinkConfig
from telerecon.local.stages import local_config, validate_local
from telerecon.local.stages.adaptive import AdaptiveParameters as AdaptiveParameters
from telerecon.options import _ONE_LINE as _ONE_LINE
from telerecon.options import ECHO_MAX as ECHO_MAX
from telerecon.options import ConfigError, Gain, cut, shown
from telerecon.options import hint as _hint
from telerecon.options import opt as _opt

# LinkConfig, ForwardConfig, AdaptiveParameters and the options' names are imported from
# here as they always were; they live beside their code now

#: the most steps (sim.T / sim.dt) a run may have: 1e9 is 11.6 simulated days at 1 ms,
#: hours of computing; beyond it a run is a typo (sim.T=1e7 meant 1e3?) more often than a plan
MAX_STEPS = 10**9


@dataclass
class SimConfig:
    """Simulation horizon and set-up."""

    T: float = _opt(100.0, "horizon (s); a multiple of sim.dt, at most 1e9 steps")
    dt: float = _opt(0.001, "step of the plant, the SMDO and the observers (s)")
    gravity: float = _opt(9.81, "g acting in the arm's plane (m/s^2); 0 = horizontal plane")
    seed: int = _opt(0, "seed of the disturbance generator and the link's faults")
    q0: list[float] = _opt([0.1, 0.1], "initial angles, one per joint (rad)")
    qd0: list[float] = _opt([0.0, 0.0], "initial velocities, one per joint (rad/s)")


@dataclass
class RobotConfig:
    """The remote robot (the plant MuJoCo simulates)."""

    mjcf: str = _opt("two_link_arm.xml", "bundled MJCF name, or a path (relative to the "
                     "TOML file that names it; to the cwd in --set)")


@dataclass
class ControllerConfig:
    """Remote PD law tau = kp (q_r - q) + kd (qd_r - qd) + w, held over each step."""

    kp: Gain = _opt(30.0, "PD stiffness (N m/rad; one value or one per joint)")
    kd: Gain = _opt(10.0, "PD damping (N m s/rad; one value or one per joint)")


@dataclass
class ReferenceConfig:
    """The reference the local side commands.

    ``paper``: q_ra = ramp_rate t up to ramp_end, then held; q_rb = amplitude_b
    sin(omega_b t).  ``sines`` (any arm): q_rj = offset_j + amplitude_j sin(omega_j t
    + phase_j), one entry per joint.  ``file`` (any arm): a recorded reference,
    ``reference.file``, a CSV (header line, comma-separated) or Parquet table with
    a column ``t`` (s, finite, strictly increasing) and one column ``q_r0``,
    ``q_r1``, ... per joint (rad; other columns are ignored), linearly
    interpolated (:class:`~telerecon.remote.reference.FileReference`).
    """

    kind: Literal["paper", "sines", "file"] = _opt(
        "paper", "paper: ramp and sine of Section 4; sines: one sine per joint (any arm); "
        "file: recorded in reference.file")
    file: str = _opt("", "file: CSV or Parquet with columns t (s, increasing) and q_r0, q_r1, "
                     "... (rad), interpolated linearly; a path relative to the TOML file that "
                     "names it (to the cwd in --set)")
    offset: list[float] = _opt([], "sines: offset per joint (rad)")
    amplitude: list[float] = _opt([], "sines: amplitude per joint (rad)")
    omega: list[float] = _opt([], "sines: angular frequency per joint (rad/s)")
    phase: list[float] = _opt([], "sines: phase per joint (rad)")

    ramp_rate: float = _opt(0.02, "paper: slope of q_ra up to ramp_end (rad/s)")
    # the paper prints "t >= 65"; read as a typo for 60
    ramp_end: float = _opt(60.0, "paper: time q_ra stops rising and is held (s)")
    amplitude_b: float = _opt(0.5, "paper: amplitude of q_rb (rad)")
    omega_b: float = _opt(0.2, "paper: angular frequency of q_rb (rad/s)")


@dataclass
class DisturbanceConfig:
    """Uniform random torque w ~ U[-amplitude, amplitude] per joint, redrawn every step."""

    amplitude: float = _opt(0.0, "w ~ U[-a, a] per joint, redrawn every step (N m)")


@dataclass
class SensorConfig:
    """What the remote's drive measures: its PD law, its SMDO and everything it sends use
    the measured values, the metrics the true state (remote/sensor.py).  The defaults are
    perfect sensing."""

    q_noise: float = _opt(0.0, "standard deviation of the angle noise (rad)")
    qd_noise: float = _opt(0.0, "standard deviation of the velocity noise (rad/s)")
    resolution: float = _opt(0.0, "rad per encoder count, the angle truncated to a count "
                             "(2 pi / 2^17 for 17 bits); 0 = exact")
    velocity: Literal["true", "difference", "filtered"] = _opt(
        "true", "true: the velocity itself (plus qd_noise); difference: of successive "
        "measured angles over sim.dt, as a drive; filtered: that difference through a "
        "first-order low-pass at sensor.velocity_cutoff")
    velocity_cutoff: float = _opt(50.0, "filtered: the low-pass cut-off (Hz), at most half "
                                  "the sample rate 1/(2 sim.dt)")


@dataclass
class SmdoConfig:
    """Super-twisting sliding-mode disturbance observer (paper eqs. 4-7)."""

    lambda1: Gain = _opt(0.3, "SMDO gain l1 on sgn e1, eq. 5 (one value or one per joint)")
    lambda2: Gain = _opt(0.3, "SMDO gain l2 on e1, eq. 5 (one value or one per joint)")
    lambda3: Gain = _opt(0.3, "SMDO gain l3 on sgn e1, eq. 6 (one value or one per joint)")
    lambda4: Gain = _opt(0.5, "SMDO gain l4 on e1, eq. 6 (one value or one per joint)")
    lambda5: Gain = _opt(0.5, "SMDO leak l5 on eta, eq. 6 (one value or one per joint)")
    k: float = _opt(0.1, "SMDO scale k: tau_hat = k eta_hat (must be > 0)")
    #: ``printed``: eta_dot = l3 sgn e1 + l4 e1 - l5 eta (eq. 6 as printed);
    #: ``k_scaled``: the same times k (the reading eq. 9 implies)
    variant: Literal["printed", "k_scaled"] = _opt(
        "printed", "printed: eq. 6 as printed; k_scaled: eq. 6 times k (as eq. 9 implies)")


@dataclass
class NominalConfig:
    """The model the observers use (equal to the plant in the ideal case)."""

    # "" keeps every existing config's numbers: the nominal model is then built from
    # the remote's own file, as it always was
    mjcf: str = _opt("", "the local side's own MJCF of the robot (same joints): bundled name "
                     "or path, relative to the TOML file that names it (to the cwd in --set);"
                     " \"\" = robot.mjcf")
    backend: Literal["analytic", "mujoco"] = _opt(
        "analytic", "analytic: compiled two-link model; mujoco: MuJoCo from the MJCF "
        "(nominal.mjcf, else robot.mjcf)")
    mass_scale: float = _opt(1.0, "every body's mass and inertia times this (mujoco backend)")
    body_mass_scale: dict[str, float] = _opt(
        {}, "per-body factors on top, e.g. {link3 = 0.8} (mujoco backend)")
    m_a: float = _opt(1.0, "analytic: mass of the first link (kg)")
    m_b: float = _opt(0.5, "analytic: mass of the second link (kg)")
    l_a: float = _opt(0.5, "analytic: length of the first link (m)")
    l_b: float = _opt(0.5, "analytic: length of the second link (m)")


#: ``[local]``: the local side's own keys and every built-in stage's, flat, in the order
#: of telerecon.local.registry.BUILT_IN_MODULES; each stage declares its own beside its
#: code (local/stages/), and an instance is one of each stage's config class
LocalConfig = local_config()


@dataclass
class MetricsConfig:
    """How results are scored."""

    diverge_threshold: float = _opt(
        math.pi, "an angle error above this (rad) on any joint counts as diverged")


@dataclass
class LogConfig:
    """Rerun logging."""

    every: int = _opt(10, "log every n-th sample to Rerun (1 = every step)")


@dataclass
class Config:
    """A whole scenario."""

    sim: SimConfig = field(default_factory=SimConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    smdo: SmdoConfig = field(default_factory=SmdoConfig)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    nominal: NominalConfig = field(default_factory=NominalConfig)
    local: LocalConfig = field(default_factory=LocalConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    log: LogConfig = field(default_factory=LogConfig)

    @property
    def steps(self) -> int:
        """Number of samples, T / dt."""
        return round(self.sim.T / self.sim.dt)

    @property
    def delay_steps(self) -> int:
        """The channel delay in steps, d / dt."""
        return round(self.channel.delay / self.sim.dt)

    def to_dict(self) -> dict[str, Any]:
        return as_plain(self)


#: values that dataclasses.asdict hands back as they are (its deepcopy of them is themselves)
_ATOMS = frozenset({int, float, str, bool, type(None)})


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


def as_plain(obj: Any) -> Any:
    """``dataclasses.asdict(obj)``, the same dict: a config is copied on every override
    and keyed on every run (about 2000 times in the test suite), and asdict's generic
    walk (a deepcopy per leaf) cost 0.5 ms a config.  A config holds tables, lists,
    dicts and scalars (tests/test_config.py compares the two on every preset)."""
    t = type(obj)
    if t in _ATOMS:
        return obj
    if t is list:
        return [as_plain(v) for v in obj]
    if t is dict:
        return {as_plain(k): as_plain(v) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {name: as_plain(getattr(obj, name)) for name in _field_names(t)}
    if t is tuple:
        return tuple(as_plain(v) for v in obj)
    return copy.deepcopy(obj)  # what asdict does with any other leaf


@dataclass
class Scenario:
    """A named config, possibly with several cases (values of swept keys)."""

    name: str
    description: str
    config: Config
    cases: dict[str, list[Any]] = field(default_factory=dict)

    def expand(self) -> list[tuple[str, dict[str, Any], Config]]:
        """``(label, overrides, config)`` per case; one unlabelled case when there are none."""
        if not self.cases:
            return [("", {}, self.config)]
        keys = list(self.cases)
        out = []
        for values in itertools.product(*(self.cases[k] for k in keys)):
            overrides = dict(zip(keys, values, strict=True))
            cfg = apply_overrides(self.config, overrides)
            label = ",".join(f"{k}={_fmt(v)}" for k, v in overrides.items())
            out.append((label, overrides, cfg))
        return out


def _fmt(v: Any) -> str:
    return repr(v) if isinstance(v, str) else str(v)


# --------------------------------------------------------------------------
# key handling


def _sections() -> dict[str, type]:
    return _field_types(Config)


def _keys_of(prefix: str, cls: type) -> list[str]:
    keys = []
    for name, typ in _field_types(cls).items():
        if dataclasses.is_dataclass(typ):  # a nested table, e.g. channel.forward
            keys += _keys_of(f"{prefix}.{name}", typ)
        else:
            keys.append(f"{prefix}.{name}")
    return keys


def valid_keys() -> list[str]:
    """Every dotted key ``--set`` accepts."""
    return list(_valid_keys())


@functools.cache
def _valid_keys() -> tuple[str, ...]:
    # every override and every [cases] key is looked up here: walked once, not each time
    keys = []
    for sec, cls in _sections().items():
        keys += _keys_of(sec, cls)
    return tuple(keys)


@dataclass(frozen=True)
class KeyInfo:
    """One key of ``telerecon keys``: its name, type, default and meaning."""

    key: str  #: dotted key, e.g. ``channel.delay``
    type: str  #: what it accepts, e.g. ``number``, ``list of numbers``, ``'eta'|'tau'``
    default: str  #: the default as a TOML value
    meaning: str  #: one line, with the unit


def _type_name(typ: Any) -> str:
    origin = typing.get_origin(typ)
    simple = {float: "number", int: "integer", bool: "bool", str: "string"}
    if typ in simple:
        return simple[typ]
    if origin is Literal:
        return "|".join(repr(c) for c in typing.get_args(typ))
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_type_name(a).split()[0] for a in typing.get_args(typ))
    if origin is list:
        return f"list of {_type_name(typing.get_args(typ)[0])}s"
    if origin is dict:
        return f"table of {_type_name(typing.get_args(typ)[1])}s"
    return str(typ)  # pragma: no cover


def _toml_value(v: Any) -> str:
    """``v`` written as a TOML value (what ``--set`` would take)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


def describe_keys() -> list[KeyInfo]:
    """Every key ``--set`` accepts, with its type, default and meaning, in config order.

    The meanings are the fields' own (``_opt`` metadata in this module), the
    single source of truth ``telerecon keys`` prints.
    """
    out: list[KeyInfo] = []

    def walk(prefix: str, obj: Any) -> None:
        hints = _field_types(type(obj))
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(f"{prefix}{f.name}.", value)
            else:
                out.append(KeyInfo(f"{prefix}{f.name}", _type_name(hints[f.name]),
                                   _toml_value(value), f.metadata.get("doc", "")))

    walk("", Config())
    return out


def _unknown(key: str, candidates: list[str]) -> ConfigError:
    return ConfigError(f"unknown config key '{cut(key)}'{_hint(key, candidates)}")


@functools.cache
def _field_types(cls: type) -> dict[str, Any]:
    # resolving a dataclass's string annotations costs ~0.1 ms a class, on every
    # --set and every case of a sweep; the classes never change after import.  The
    # callers only read the dict.
    return typing.get_type_hints(cls)


def _check_value(key: str, value: Any, typ: Any) -> Any:
    """Check ``value`` against the annotation ``typ``; return it normalised."""
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} must be a number, got {shown(value)}")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond any float
            value = math.inf
        if not math.isfinite(value):
            raise ConfigError(f"{key} must be finite, got {shown(value)}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {shown(value)}")
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {shown(value)}")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {shown(value)}")
        return value
    origin = typing.get_origin(typ)  # (after the scalars: most values are one)
    if origin is Literal:  # an enum field: the one place its choices are checked
        choices = typing.get_args(typ)
        if not isinstance(value, str) or value not in choices:
            names = " or ".join(repr(c) for c in choices)
            raise ConfigError(f"{key} must be {names}, got {shown(value)}"
                              f"{_hint(str(value), [str(c) for c in choices])}")
        return value
    if origin in (types.UnionType, typing.Union):
        for alt in typing.get_args(typ):
            try:
                return _check_value(key, value, alt)
            except ConfigError:
                pass
        raise ConfigError(f"{key} must be a number or a list of numbers, got {shown(value)}")
    if origin is dict:
        kt, vt = typing.get_args(typ)
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table, e.g. {{name = 1.0}}, got {shown(value)}")
        return {_check_value(f"{key} key", k, kt): _check_value(f"{key}.{cut(str(k))}", v, vt)
                for k, v in value.items()}
    if origin is list:
        (item,) = typing.get_args(typ)
        if isinstance(value, str) and item is str:  # --set local.methods=proposed,hgp
            value = [v.strip() for v in value.strip().strip("[]").split(",") if v.strip()]
        if not isinstance(value, list):
            raise ConfigError(f"{key} must be a list, got {shown(value)}")
        if item is float and all(type(v) is float and math.isfinite(v) for v in value):
            return list(value)  # what the loop below gives such a list, without its keys
        return [_check_value(f"{key}[{i}]", v, item) for i, v in enumerate(value)]
    raise ConfigError(f"{key}: unsupported type {typ}")  # pragma: no cover


def _build(data: dict[str, Any], where: str) -> Config:
    sections = _sections()
    kwargs = {}
    at = f"{cut(where, tail=True)}: " if where else ""
    for sec, body in data.items():
        if sec not in sections:
            raise ConfigError(f"{at}unknown section [{cut(str(sec))}]"
                              f"{_hint(str(sec), list(sections))}")
        if not isinstance(body, dict):
            raise ConfigError(f"{at}[{sec}] must be a table")
        kwargs[sec] = _build_table(sec, sections[sec], body, where)
    cfg = Config(**kwargs)
    validate(cfg)
    return cfg


@functools.cache
def _tables(cls: type) -> frozenset[str]:
    """The fields of ``cls`` that are tables of their own (dataclasses)."""
    return frozenset(k for k, t in _field_types(cls).items() if dataclasses.is_dataclass(t))


def _build_table(prefix: str, cls: type, body: dict[str, Any], where: str):
    hints = _field_types(cls)
    tables = _tables(cls)
    vals = {}
    for k, v in body.items():
        key = f"{prefix}.{k}"
        if k not in hints:
            raise _unknown(key, valid_keys())
        if k in tables:
            if not isinstance(v, dict):
                raise ConfigError(f"{cut(where, tail=True)}: [{key}] must be a table" if where
                                  else f"{key} must be a table")
            vals[k] = _build_table(key, hints[k], v, where)
        else:
            vals[k] = _check_value(key, v, hints[k])
    return cls(**vals)


def validate(cfg: Config) -> None:
    """Check the values make sense together; raise :class:`ConfigError` if not."""
    s = cfg.sim
    if s.dt <= 0:
        raise ConfigError(f"sim.dt must be positive, got {s.dt}")
    if s.T <= 0:
        raise ConfigError(f"sim.T must be positive, got {s.T}")
    n = s.T / s.dt
    if not math.isfinite(n) or n > MAX_STEPS:
        raise ConfigError(f"sim.T / sim.dt is {n:.3g} steps ({s.T:g} s at {s.dt:g} s); a run "
                          f"has at most {MAX_STEPS:.0e} steps")
    if abs(n - round(n)) > 1e-6:
        raise ConfigError(f"sim.T ({s.T}) must be a multiple of sim.dt ({s.dt})")
    if round(n) < 1:
        raise ConfigError(f"sim.T ({s.T:g} s) must be at least one step, sim.dt ({s.dt:g} s)")
    if s.seed < 0:
        raise ConfigError(f"sim.seed must be non-negative, got {s.seed}")
    if s.seed >= 2**63:  # a seed is an int64 column in sweep results
        raise ConfigError(f"sim.seed must be below 2**63, got {shown(s.seed)}")
    validate_channel(cfg)
    validate_local(cfg)
    if len(s.q0) != len(s.qd0):
        raise ConfigError("sim.q0 and sim.qd0 must have one entry per joint")
    r = cfg.reference
    if r.kind == "sines" and not (len(r.offset) == len(r.amplitude) == len(r.omega)
                                  == len(r.phase) == len(s.q0)):
        raise ConfigError("reference.offset, amplitude, omega and phase need one entry per "
                          "joint of sim.q0")
    if r.kind == "file":
        _check_reference_file(r.file, len(s.q0))
    if cfg.nominal.mass_scale <= 0 or any(v <= 0 for v in cfg.nominal.body_mass_scale.values()):
        raise ConfigError("nominal.mass_scale and nominal.body_mass_scale must be positive")
    for key in ("m_a", "m_b", "l_a", "l_b"):
        if getattr(cfg.nominal, key) <= 0:
            raise ConfigError(f"nominal.{key} must be positive")
    if cfg.smdo.k <= 0:
        raise ConfigError("smdo.k must be positive")
    if cfg.disturbance.amplitude < 0:
        raise ConfigError("disturbance.amplitude must be non-negative")
    _validate_sensor(cfg.sensor, s.dt)
    if cfg.metrics.diverge_threshold <= 0:
        raise ConfigError("metrics.diverge_threshold must be positive")
    if cfg.log.every < 1:
        raise ConfigError("log.every must be at least 1")
    _mjcf_path(cfg.robot.mjcf, None, "")  # it exists, before anything is built
    if cfg.nominal.mjcf:
        _mjcf_path(cfg.nominal.mjcf, None, "", "nominal.mjcf")
        _check_nominal_joints(cfg.robot.mjcf, cfg.nominal.mjcf)


def _validate_sensor(c: SensorConfig, dt: float) -> None:
    for key in ("q_noise", "qd_noise", "resolution"):
        if getattr(c, key) < 0:
            raise ConfigError(f"sensor.{key} must be non-negative, got {shown(getattr(c, key))}")
    if c.velocity == "filtered":
        nyquist = 0.5 / dt
        if not 0 < c.velocity_cutoff <= nyquist:
            raise ConfigError(f"sensor.velocity_cutoff ({c.velocity_cutoff:g} Hz) must be "
                              f"above 0 and at most half the sample rate, 1/(2 sim.dt) = "
                              f"{nyquist:g} Hz")


# --------------------------------------------------------------------------
# the robot's MJCF


def bundled_mjcf() -> list[str]:
    """The names of the bundled MJCF assets (``robot.mjcf`` may name one)."""
    return list(_bundled_mjcf())


@functools.cache
def _bundled_mjcf() -> tuple[str, ...]:
    # the package's own files, listed once: every config built looked a name up here
    return tuple(sorted(e.name for e in files("telerecon.assets").iterdir()
                        if e.name.endswith(".xml")))


def _is_file(p: Any) -> bool:
    """``p.is_file()``, False for a name the OS cannot even look up (too long, a NUL)."""
    try:
        return p.is_file()
    except (OSError, ValueError):
        return False


def _is_dir(p: Any) -> bool:
    try:
        return p.is_dir()
    except (OSError, ValueError):
        return False


#: the keys that name an MJCF file: the remote's robot and the local side's own model of
#: it; both are resolved alike (:func:`_mjcf_path`), in a TOML file, [cases] and --set
MJCF_KEYS = ("robot.mjcf", "nominal.mjcf")


def _mjcf_path(name: str, folder: Path | None, where: str, key: str = "robot.mjcf") -> str:
    """``robot.mjcf`` (or the MJCF key ``key``) as the run uses it: an absolute path, or a
    bundled asset's name.

    A relative path is taken from ``folder`` (the TOML file's own folder), or
    from the current directory when ``folder`` is None (``--set``, the API);
    failing that it may name a bundled asset.  Not found anywhere is a
    :class:`ConfigError` that says every place it looked.  ``nominal.mjcf``'s
    "" (the remote's file) stays "".
    """
    if key == "nominal.mjcf" and name == "":
        return name
    try:
        p = Path(name).expanduser()
    except (RuntimeError, ValueError):  # "~user" of no one
        p = Path(name)
    cand = p if p.is_absolute() else (folder if folder is not None else Path.cwd()) / p
    if _is_file(cand):
        return name if cand == p else os.path.abspath(cand)
    bundled = bundled_mjcf()
    if name in bundled:
        return name
    at = f"{cut(where, tail=True)}: " if where else ""
    what = "is a directory" if _is_dir(cand) else "not found"
    cand = Path(os.path.abspath(cand))
    raise ConfigError(f"{at}{key} {shown(name)} {what}: looked for "
                      f"{cut(str(cand), tail=True)} and among the bundled assets "
                      f"({', '.join(bundled)})")


def _resolve_mjcf_in(data: dict[str, Any], folder: Path | None, where: str) -> None:
    """Resolve each key of :data:`MJCF_KEYS` (and a ``[cases]`` list of them) of one file's
    tables in place."""
    cases = data.get("cases")
    for key in MJCF_KEYS:
        table, name = key.split(".")
        body = data.get(table)
        if isinstance(body, dict) and isinstance(body.get(name), str):
            body[name] = _mjcf_path(body[name], folder, where, key)
        if isinstance(cases, dict) and isinstance(cases.get(key), list):
            cases[key] = [_mjcf_path(v, folder, where, key) if isinstance(v, str) else v
                          for v in cases[key]]


def _check_nominal_joints(robot: str, nominal: str) -> None:
    """``nominal.mjcf`` has the remote robot's joints (what that means:
    :func:`telerecon.robot.mjcf.joint_mismatch`), or one ConfigError line naming the
    first difference.  Both files compile (cached on each file's path, size and time)."""
    from telerecon.robot.mjcf import joint_mismatch

    why = joint_mismatch(_joints_of(robot, "robot.mjcf"), _joints_of(nominal, "nominal.mjcf"))
    if why is not None:
        raise ConfigError(f"nominal.mjcf {cut(nominal, tail=True)!r} {why} (robot.mjcf "
                          f"{cut(robot, tail=True)!r}): the local model needs the robot's "
                          "joints, of the same types, in the same order")


def _joints_of(name: str, key: str) -> tuple[tuple[str, str], ...]:
    """The joints of the MJCF ``name`` (a resolved ``key``), compiled once per file version."""
    from telerecon.robot.mjcf import resolve_mjcf

    path = resolve_mjcf(name)
    st = path.stat()
    return _compiled_joints(str(path), st.st_size, st.st_mtime_ns, key)


@functools.lru_cache(maxsize=64)
def _compiled_joints(path: str, size: int, mtime_ns: int, key: str
                     ) -> tuple[tuple[str, str], ...]:
    # size and mtime_ns are the cache key only: an edited file is compiled again.
    # A sweep validates every case, so each pair of files is compiled once, not per case.
    from telerecon.robot.mjcf import joints, load_spec

    try:
        model = load_spec(path).compile()
    except Exception as e:  # noqa: BLE001 - MuJoCo's parse or compile error, of any kind
        why = " ".join(str(e).split()) or type(e).__name__  # MuJoCo's lines, as one
        raise ConfigError(f"{key} {cut(path, tail=True)!r}: MuJoCo cannot load it "
                          f"({cut(why)})") from None
    return tuple(joints(model))  # a tuple: the cache hands the same one to every caller


def _reference_path(name: str, folder: Path | None) -> str:
    """``reference.file`` as the run uses it: absolute, from ``folder`` (the TOML file's
    own) or the current directory when None (``--set``, the API); "" stays "".

    Whether it exists is checked by :func:`validate`, and only for ``kind = "file"``.
    """
    if not name:
        return name
    try:
        p = Path(name).expanduser()
    except (RuntimeError, ValueError):  # "~user" of no one
        p = Path(name)
    return os.path.abspath(p if p.is_absolute() else
                           (folder if folder is not None else Path.cwd()) / p)


def _resolve_reference_in(data: dict[str, Any], folder: Path | None) -> None:
    """Resolve ``reference.file`` (and a ``[cases]`` list of them) of one file's tables."""
    ref = data.get("reference")
    if isinstance(ref, dict) and isinstance(ref.get("file"), str):
        ref["file"] = _reference_path(ref["file"], folder)
    cases = data.get("cases")
    if isinstance(cases, dict) and isinstance(cases.get("reference.file"), list):
        cases["reference.file"] = [_reference_path(v, folder) if isinstance(v, str) else v
                                   for v in cases["reference.file"]]


def _check_reference_file(path: str, n_joints: int) -> None:
    """``reference.file`` can be read and commands ``n_joints`` joints, or a ConfigError."""
    if not path:
        raise ConfigError("reference.kind = 'file' needs reference.file: a CSV or Parquet "
                          "file with columns t and q_r0, q_r1, ...")
    from telerecon.remote.reference import load_reference_file

    at = f"reference.file {cut(path, tail=True)!r}"
    try:
        ref = load_reference_file(path)
    except ValueError as e:
        raise ConfigError(f"{at}: {e}") from None
    if ref.n_joints != n_joints:
        raise ConfigError(f"{at} commands {ref.n_joints} joints (q_r0 .. q_r{ref.n_joints - 1})"
                          f"; sim.q0 has {n_joints}")


# --------------------------------------------------------------------------
# overrides


def parse_value(text: str) -> Any:
    """A ``--set`` value: TOML if it parses, else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()
    except RecursionError:
        raise ConfigError(f"--set value {shown(text)} is nested too deeply") from None


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["a.b=1", ...]`` to ``{"a.b": 1, ...}``."""
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects KEY=VALUE, got {shown(item)}")
        out[key.strip()] = parse_value(text)
    return out


def apply_overrides(cfg: Config, overrides: dict[str, Any]) -> Config:
    """A copy of ``cfg`` with dotted-key overrides applied and validated.

    A relative ``robot.mjcf``, ``nominal.mjcf`` or ``reference.file`` here is taken
    from the current directory.
    """
    data = cfg.to_dict()
    keys = _valid_keys()
    for key, value in overrides.items():
        if key not in keys:
            raise _unknown(key, list(keys))
        if key in MJCF_KEYS and isinstance(value, str):
            value = _mjcf_path(value, None, "", key)
        if key == "reference.file" and isinstance(value, str):
            value = _reference_path(value, None)
        *tables, name = key.split(".")
        node = data
        for t in tables:
            node = node[t]
        node[name] = value
    return _build(data, "")


# --------------------------------------------------------------------------
# presets


def preset_dir():
    return files("telerecon.scenarios.presets")


def list_presets() -> list[tuple[str, str]]:
    """``(name, description)`` of every bundled preset, sorted by name."""
    out = []
    for entry in preset_dir().iterdir():
        if entry.name.endswith(".toml"):
            data = tomllib.loads(entry.read_text())
            out.append((entry.name[:-5], data.get("scenario", {}).get("description", "")))
    return sorted(out)


def _path_like(name: str) -> bool:
    """Whether ``name`` can only be a path (a preset name has no folder and no suffix)."""
    return (name.endswith(".toml") or "/" in name or os.sep in name
            or (os.altsep is not None and os.altsep in name))


def _decode(raw: bytes, where: str) -> str:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise ConfigError(f"{cut(where, tail=True)} is not UTF-8: byte 0x{raw[e.start]:02x} "
                          f"at byte offset {e.start} (line {line}); TOML files are UTF-8"
                          ) from None
    return text.removeprefix("\ufeff")  # a byte-order mark is not TOML, but harmless


def _read_toml(name_or_path: str, relative_to: Path | None = None
               ) -> tuple[dict[str, Any], str, str, Path | None]:
    """``(data, where, default name, folder)`` of a bundled preset name or a TOML path.

    A relative path in an ``extend`` is taken from the extending file's folder.
    ``folder`` is the file's own folder (None for a bundled preset), against
    which its relative ``robot.mjcf`` is resolved.
    """
    p = Path(name_or_path)
    if relative_to is not None and not p.is_absolute():
        p = relative_to / p
    entry = (None if _path_like(name_or_path) or not name_or_path
             else preset_dir().joinpath(f"{name_or_path}.toml"))
    shown_p = cut(str(p), tail=True)
    if _is_file(p):
        try:
            raw = p.read_bytes()
        except OSError as e:
            raise ConfigError(f"cannot read {shown_p}: {e.strerror or e}") from None
        where, name, folder = str(p), p.stem, p.parent
        text = _decode(raw, where)
    elif entry is not None and _is_file(entry):
        where, name, folder = f"preset {name_or_path}", name_or_path, None
        text = entry.read_text()
    elif name_or_path and _is_dir(p):
        raise ConfigError(f"{shown_p} is a directory, not a TOML file or a preset name")
    elif entry is None:
        raise ConfigError(f"config file not found: {shown_p}")
    else:
        names = [n for n, _ in list_presets()]
        raise ConfigError(f"unknown scenario {shown(name_or_path)} (see 'telerecon list')"
                          f"{_hint(name_or_path, names)}")
    try:
        data = copy.deepcopy(_parsed_toml(text))  # the callers change their tables
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{cut(where, tail=True)}: malformed TOML: {e}") from None
    except RecursionError:
        raise ConfigError(f"{cut(where, tail=True)}: malformed TOML: nested too deeply"
                          ) from None
    return data, where, name, folder


@functools.lru_cache(maxsize=64)
def _parsed_toml(text: str) -> dict[str, Any]:
    """``tomllib.loads(text)``, parsed once per text: every config built from a preset
    (each of its extend chain, each case of a sweep) parsed the same files again, ~0.6 ms
    each; a deep copy of the tables is a tenth of that."""
    return tomllib.loads(text)


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``: tables merge key by key, any other value replaces."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k),
                                                                            dict) else v
    return out


#: the keys of a preset's ``[scenario]`` table, and what each must be
SCENARIO_KEYS = {"name": "a string", "description": "a string",
                 "extend": "a preset name or a TOML path"}


def _check_meta(meta: dict[str, Any], at: str) -> None:
    """``[scenario]`` names only :data:`SCENARIO_KEYS`, each a string.

    A misspelt key (``extends`` for ``extend``) would otherwise be ignored: the
    file would run without its base and give other numbers without a word.
    """
    for k, v in meta.items():
        if k not in SCENARIO_KEYS:
            raise ConfigError(f"{at}: unknown key '{cut(str(k))}' in [scenario] (known: "
                              f"{', '.join(SCENARIO_KEYS)}){_hint(str(k), list(SCENARIO_KEYS))}")
        if not isinstance(v, str):
            raise ConfigError(f"{at}: [scenario] {k} must be {SCENARIO_KEYS[k]}, got {shown(v)}")


def _load_data(name_or_path: str, relative_to: Path | None = None,
               chain: tuple[str, ...] = ()) -> tuple[dict[str, Any], str, str]:
    """A preset's tables with its ``extend`` chain resolved: ``(data, where, name)``.

    ``[scenario] extend = "ideal"`` (a preset name or a TOML path) starts from
    that preset: every table it states is merged over the base's, key by key,
    and ``[cases]`` is the base's unless it states its own.  ``name`` and
    ``description`` are never inherited.  Each file's relative ``robot.mjcf``
    is taken from that file's own folder.
    """
    data, where, name, folder = _read_toml(name_or_path, relative_to)
    meta = data.get("scenario", {})
    at = cut(where, tail=True)
    if not isinstance(meta, dict) or not isinstance(data.get("cases", {}), dict):
        raise ConfigError(f"{at}: [scenario] and [cases] must be tables")
    _check_meta(meta, at)
    _resolve_mjcf_in(data, folder, where)
    _resolve_reference_in(data, folder)
    base_name = meta.get("extend")
    if base_name is None:
        return data, where, name
    if where in chain:
        raise ConfigError(f"{at}: extend goes round in a circle "
                          f"({cut(' -> '.join(chain), tail=True)})")
    base, _, _ = _load_data(base_name, folder, (*chain, where))
    own = {k: v for k, v in data.items() if k != "scenario"}
    merged = _merged({k: v for k, v in base.items() if k not in ("scenario", "cases")}, own)
    if "cases" not in own and "cases" in base:
        merged["cases"] = base["cases"]
    merged["scenario"] = {k: v for k, v in meta.items() if k != "extend"}
    return merged, where, name


def load_scenario(name_or_path: str, overrides: dict[str, Any] | None = None,
                  validate_cases: bool = True) -> Scenario:
    """Load a bundled preset by name, or a TOML file by path, and apply overrides.

    With ``validate_cases`` (the default) every case of ``[cases]`` must be a
    valid config; a sweep turns it off, since there an invalid case is a row.
    """
    data, where, default_name = _load_data(name_or_path)
    meta = data.pop("scenario", {})
    cases = data.pop("cases", {})
    cfg = _build(data, where)
    overrides = dict(overrides or {})
    # An override of a swept key pins it: the case list collapses to that value.
    cases = {k: v for k, v in cases.items() if k not in overrides}
    for key, values in cases.items():
        if key not in valid_keys():
            raise _unknown(key, valid_keys())
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{cut(where, tail=True)}: [cases] '{key}' must be a non-empty "
                              "list")
    cfg = apply_overrides(cfg, overrides) if overrides else cfg
    scenario = Scenario(
        name=str(meta.get("name", default_name)),
        description=str(meta.get("description", "")),
        config=cfg,
        cases=cases,
    )
    if validate_cases:
        scenario.expand()  # validate every case now, before any work is done
    return scenario
