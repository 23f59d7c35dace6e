"""Declarative scenario configs: TOML presets validated into dataclasses.

A preset is a TOML file whose tables mirror the dataclasses below
(``[sim]``, ``[controller]``, ``[smdo]``, ...).  Every field has a default, so a
preset only states what differs.  ``--set key=value`` overrides any field by
its dotted key (``channel.delay=1``); values are parsed as TOML, and a bare word
is taken as a string (``smdo.variant=k_scaled``).

A preset may also carry a ``[cases]`` table, ``"dotted.key" = [v1, v2, ...]``:
the scenario then runs once per value (the Cartesian product when several
keys are given), e.g. the paper's Fig. 8 at d = 1, 2, 3 s.

Every problem is a :class:`ConfigError` with a one-line message; the command
line turns it into exit status 2.
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any, Literal

from telerecon.local.registry import PAPER

#: a gain: one value for every joint, or a list with one per joint
Gain = float | list[float]


class ConfigError(ValueError):
    """Bad user input: an unknown key, a wrong type, an impossible value."""




@dataclass
class SimConfig:
    """Simulation horizon and set-up."""

    T: float = 100.0  #: horizon (s)
    dt: float = 0.001  #: step of the plant, the SMDO and the observers (s)
    gravity: float = 9.81  #: g acting in the arm's plane (m/s^2); 0 = horizontal plane
    seed: int = 0  #: seed of the disturbance generator
    q0: list[float] = field(default_factory=lambda: [0.1, 0.1])  #: initial angles (rad)
    qd0: list[float] = field(default_factory=lambda: [0.0, 0.0])  #: initial velocities (rad/s)


@dataclass
class RobotConfig:
    """The remote robot (the plant MuJoCo simulates)."""

    mjcf: str = "two_link_arm.xml"  #: bundled asset name or path


@dataclass
class ControllerConfig:
    """Remote PD law tau = kp (q_r - q) + kd (qd_r - qd) + w, held over each step."""

    kp: Gain = 30.0  #: N m / rad (one value, or one per joint)
    kd: Gain = 10.0  #: N m s / rad


@dataclass
class ReferenceConfig:
    """The reference the local side commands.

    ``paper``: q_ra = ramp_rate t up to ramp_end, then held; q_rb = amplitude_b
    sin(omega_b t).  ``sines`` (any arm): q_rj = offset_j + amplitude_j sin(omega_j t
    + phase_j), one entry per joint.
    """

    kind: Literal["paper", "sines"] = "paper"
    offset: list[float] = field(default_factory=list)  #: rad (sines)
    amplitude: list[float] = field(default_factory=list)  #: rad (sines)
    omega: list[float] = field(default_factory=list)  #: rad/s (sines)
    phase: list[float] = field(default_factory=list)  #: rad (sines)

    ramp_rate: float = 0.02  #: rad/s
    ramp_end: float = 60.0  #: s (the paper prints "t >= 65"; read as a typo for 60)
    amplitude_b: float = 0.5  #: rad
    omega_b: float = 0.2  #: rad/s


@dataclass
class DisturbanceConfig:
    """Uniform random torque w ~ U[-amplitude, amplitude] per joint, redrawn every step."""

    amplitude: float = 0.0  #: N m


@dataclass
class SmdoConfig:
    """Super-twisting sliding-mode disturbance observer (paper eqs. 4-7)."""

    lambda1: Gain = 0.3
    lambda2: Gain = 0.3
    lambda3: Gain = 0.3
    lambda4: Gain = 0.5
    lambda5: Gain = 0.5
    k: float = 0.1
    #: ``printed``: eta_dot = l3 sgn e1 + l4 e1 - l5 eta (eq. 6 as printed);
    #: ``k_scaled``: the same times k (the reading eq. 9 implies)
    variant: Literal["printed", "k_scaled"] = "printed"


@dataclass
class LinkConfig:
    """One direction of the link (see channel/packets.py for the packet model)."""

    delay: float = 0.0  #: constant (or mean) delay d0 (s); a multiple of sim.dt on a constant link
    delay_amplitude: float = 0.0  #: a of d(t) = d0 + a sin(omega t) (s)
    delay_frequency: float = 0.0  #: omega (rad/s); a * omega < 1 (Remark 3)
    jitter: float = 0.0  #: mean of the exponential extra delay per packet (s)
    loss: float = 0.0  #: long-run probability that a packet is lost
    loss_burst: float = 1.0  #: mean burst length in packets; 1 = Bernoulli
    reorder: bool = True  #: may packets overtake each other (false = FIFO)
    duplicate: float = 0.0  #: probability that a packet arrives twice
    rate: float = 0.0  #: packets per second; 0 = one per step

    @property
    def is_constant(self) -> bool:
        """A constant delay without faults: the exact constant-delay path."""
        return (self.delay_amplitude == 0 and self.jitter == 0 and self.loss == 0
                and self.duplicate == 0 and self.rate == 0)

    def link_model(self, dt: float):
        """This direction as a :class:`telerecon.channel.LinkModel` at step ``dt`` (s)."""
        from telerecon.channel import LinkModel

        period = 0 if self.rate <= 0 else max(1, round(1.0 / (self.rate * dt)))
        return LinkModel(delay=self.delay, amplitude=self.delay_amplitude,
                         frequency=self.delay_frequency, jitter=self.jitter, loss=self.loss,
                         loss_burst=self.loss_burst, reorder=self.reorder,
                         duplicate=self.duplicate, period=period)


@dataclass
class ForwardConfig(LinkConfig):
    """Local -> remote link of the commands (the reference); no delay, as in the paper."""


@dataclass
class ChannelConfig(LinkConfig):
    """Remote -> local link of the measurements and torque estimates."""

    delay: float = 2.0  #: constant (or mean) delay d0 (s)
    forward: ForwardConfig = field(default_factory=ForwardConfig)


@dataclass
class NominalConfig:
    """The model the observers use (equal to the plant in the ideal case)."""

    #: ``analytic`` (compiled two-link) or ``mujoco`` (computed by MuJoCo from the MJCF)
    backend: Literal["analytic", "mujoco"] = "analytic"
    #: every body's mass and inertia times this (mujoco backend, any MJCF)
    mass_scale: float = 1.0
    #: per-body factors on top, e.g. {link3 = 0.8} (mujoco backend)
    body_mass_scale: dict[str, float] = field(default_factory=dict)
    m_a: float = 1.0  #: kg
    m_b: float = 0.5  #: kg
    l_a: float = 0.5  #: m
    l_b: float = 0.5  #: m


@dataclass
class LocalConfig:
    """Local-side observers."""

    methods: list[str] = field(default_factory=lambda: list(PAPER))
    Kp: Gain = 20.0  #: gain of the predictive observer (1/s; one value or one per joint)
    alpha: Gain = 0.4  #: weight of the angle error in r_d (1/s)
    #: high-gain parameter of the predictor baseline (1/s); the paper does not print it.
    #: 0.3 sits inside the range where it converges without gravity at d = 1 and 2 s
    #: (it blows up from about 0.7 at d = 1 s and 0.5 at d = 2 s)
    hgp_theta: Gain = 0.3
    hgp_c1: float = 2.0
    hgp_c2: float = 1.0
    #: ``eta``: use k eta_hat_d (eq. 16); ``tau``: use M^-1(x1) tau_hat_d (Remark 3)
    torque_input: Literal["eta", "tau"] = "eta"
    #: cascade: number of stages m, each bridging d/m
    cascade_stages: int = 4
    #: cascade: the structure of each stage, ``proposed`` or ``hgp``
    cascade_stage: Literal["proposed", "hgp"] = "proposed"
    #: cascade: ``held``, every stage takes the torque that arrived (the paper's
    #: information); ``predicted``, every stage models the remote PD at its own time
    #: (twin stages; ``cascade_stage`` is then not used)
    cascade_input: Literal["held", "predicted"] = "held"
    #: twin: gain of its delayed-error correction (1/s)
    twin_Kp: Gain = 1.0
    #: oldest sample an observer uses (s); 0 = twice the worst nominal delay + 1 s
    max_age: float = 0.0
    #: modules to import first; they register plug-in observers (local/registry.py)
    plugins: list[str] = field(default_factory=list)


@dataclass
class MetricsConfig:
    """How results are scored."""

    #: an observer whose angle error exceeds this (rad) on any joint has diverged
    diverge_threshold: float = math.pi


@dataclass
class LogConfig:
    """Rerun logging."""

    every: int = 10  #: log every n-th sample (1 = every step)


@dataclass
class Config:
    """A whole scenario."""

    sim: SimConfig = field(default_factory=SimConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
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
        return dataclasses.asdict(self)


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
    return typing.get_type_hints(Config)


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
    keys = []
    for sec, cls in _sections().items():
        keys += _keys_of(sec, cls)
    return keys


def _hint(word: str, candidates: list[str] | tuple[str, ...]) -> str:
    near = difflib.get_close_matches(word, candidates, n=1, cutoff=0.5)
    return f"; did you mean '{near[0]}'?" if near else ""


def _unknown(key: str, candidates: list[str]) -> ConfigError:
    return ConfigError(f"unknown config key '{key}'{_hint(key, candidates)}")


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _check_value(key: str, value: Any, typ: Any) -> Any:
    """Check ``value`` against the annotation ``typ``; return it normalised."""
    origin = typing.get_origin(typ)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key} must be finite, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    if origin is Literal:  # an enum field: the one place its choices are checked
        choices = typing.get_args(typ)
        if value not in choices:
            names = " or ".join(repr(c) for c in choices)
            raise ConfigError(f"{key} must be {names}, got {value!r}"
                              f"{_hint(str(value), [str(c) for c in choices])}")
        return value
    if origin in (types.UnionType, typing.Union):
        errors = []
        for alt in typing.get_args(typ):
            try:
                return _check_value(key, value, alt)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(f"{key} must be a number or a list of numbers, got {value!r}")
    if origin is dict:
        kt, vt = typing.get_args(typ)
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table, e.g. {{name = 1.0}}, got {value!r}")
        return {_check_value(f"{key} key", k, kt): _check_value(f"{key}.{k}", v, vt)
                for k, v in value.items()}
    if origin is list:
        (item,) = typing.get_args(typ)
        if isinstance(value, str) and item is str:  # --set local.methods=proposed,hgp
            value = [v.strip() for v in value.strip().strip("[]").split(",") if v.strip()]
        if not isinstance(value, list):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        return [_check_value(f"{key}[{i}]", v, item) for i, v in enumerate(value)]
    raise ConfigError(f"{key}: unsupported type {typ}")  # pragma: no cover


def _build(data: dict[str, Any], where: str) -> Config:
    sections = _sections()
    kwargs = {}
    for sec, body in data.items():
        if sec not in sections:
            raise ConfigError(f"{where}: unknown section [{sec}]{_hint(sec, list(sections))}")
        if not isinstance(body, dict):
            raise ConfigError(f"{where}: [{sec}] must be a table")
        kwargs[sec] = _build_table(sec, sections[sec], body, where)
    cfg = Config(**kwargs)
    validate(cfg)
    return cfg


def _build_table(prefix: str, cls: type, body: dict[str, Any], where: str):
    hints = _field_types(cls)
    vals = {}
    for k, v in body.items():
        key = f"{prefix}.{k}"
        if k not in hints:
            raise _unknown(key, valid_keys())
        if dataclasses.is_dataclass(hints[k]):
            if not isinstance(v, dict):
                raise ConfigError(f"{where}: [{key}] must be a table" if where
                                  else f"{key} must be a table")
            vals[k] = _build_table(key, hints[k], v, where)
        else:
            vals[k] = _check_value(key, v, hints[k])
    return cls(**vals)


def _validate_link(name: str, c: LinkConfig) -> None:
    if not 0 <= c.loss < 1:
        raise ConfigError(f"{name}.loss must be in [0, 1), got {c.loss}")
    if c.loss_burst < 1:
        raise ConfigError(f"{name}.loss_burst must be at least 1 packet, got {c.loss_burst}")
    if c.jitter < 0 or c.rate < 0 or c.delay_frequency < 0:
        raise ConfigError(f"{name}.jitter, {name}.rate and {name}.delay_frequency must be "
                          "non-negative")
    if not 0 <= c.duplicate <= 1:
        raise ConfigError(f"{name}.duplicate must be in [0, 1], got {c.duplicate}")
    if abs(c.delay_amplitude) * c.delay_frequency >= 1:
        raise ConfigError(f"{name}.delay_amplitude * {name}.delay_frequency must be below 1 "
                          "(the delay's rate, Remark 3)")


def validate(cfg: Config) -> None:
    """Check the values make sense together; raise :class:`ConfigError` if not."""
    s = cfg.sim
    if s.dt <= 0:
        raise ConfigError(f"sim.dt must be positive, got {s.dt}")
    if s.T <= 0:
        raise ConfigError(f"sim.T must be positive, got {s.T}")
    if abs(s.T / s.dt - round(s.T / s.dt)) > 1e-6:
        raise ConfigError(f"sim.T ({s.T}) must be a multiple of sim.dt ({s.dt})")
    if s.seed < 0:
        raise ConfigError(f"sim.seed must be non-negative, got {s.seed}")
    d = cfg.channel.delay
    if d < 0:
        raise ConfigError(f"channel.delay must be non-negative, got {d}")
    c = cfg.channel
    # The constant-delay channel shifts whole samples and does not interpolate;
    # a packet link delivers at the first step after arrival, so any delay works.
    if c.is_constant and abs(d / s.dt - round(d / s.dt)) > 1e-6:
        raise ConfigError(
            f"channel.delay ({d} s) must be a multiple of sim.dt ({s.dt} s): "
            "the constant-delay channel does not interpolate")
    if d >= s.T:
        raise ConfigError(f"channel.delay ({d} s) must be shorter than sim.T ({s.T} s)")
    for name, link in (("channel", c), ("channel.forward", c.forward)):
        _validate_link(name, link)
    if c.forward.delay < 0:
        raise ConfigError(f"channel.forward.delay must be non-negative, got {c.forward.delay}")
    if cfg.local.max_age < 0:
        raise ConfigError("local.max_age must be non-negative")
    if cfg.local.cascade_stages < 1:
        raise ConfigError(f"local.cascade_stages must be at least 1, got "
                          f"{cfg.local.cascade_stages}")
    if not cfg.local.methods:
        raise ConfigError("local.methods must name at least one method")
    from telerecon.local.registry import import_plugins, methods

    try:
        import_plugins(cfg.local.plugins)
    except ImportError as e:
        raise ConfigError(str(e)) from None
    known = methods()
    for m in cfg.local.methods:
        if m not in known:
            raise ConfigError(f"unknown method '{m}' in local.methods (known: "
                              f"{', '.join(known)}){_hint(m, known)}")
    if len(set(cfg.local.methods)) != len(cfg.local.methods):
        raise ConfigError("local.methods lists a method twice")
    if len(s.q0) != len(s.qd0):
        raise ConfigError("sim.q0 and sim.qd0 must have one entry per joint")
    r = cfg.reference
    if r.kind == "sines" and not (len(r.offset) == len(r.amplitude) == len(r.omega)
                                  == len(r.phase) == len(s.q0)):
        raise ConfigError("reference.offset, amplitude, omega and phase need one entry per "
                          "joint of sim.q0")
    if cfg.nominal.mass_scale <= 0 or any(v <= 0 for v in cfg.nominal.body_mass_scale.values()):
        raise ConfigError("nominal.mass_scale and nominal.body_mass_scale must be positive")
    for key in ("m_a", "m_b", "l_a", "l_b"):
        if getattr(cfg.nominal, key) <= 0:
            raise ConfigError(f"nominal.{key} must be positive")
    if cfg.smdo.k <= 0:
        raise ConfigError("smdo.k must be positive")
    if cfg.disturbance.amplitude < 0:
        raise ConfigError("disturbance.amplitude must be non-negative")
    if cfg.metrics.diverge_threshold <= 0:
        raise ConfigError("metrics.diverge_threshold must be positive")
    if cfg.log.every < 1:
        raise ConfigError("log.every must be at least 1")


# --------------------------------------------------------------------------
# overrides


def parse_value(text: str) -> Any:
    """A ``--set`` value: TOML if it parses, else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["a.b=1", ...]`` to ``{"a.b": 1, ...}``."""
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        out[key.strip()] = parse_value(text)
    return out


def apply_overrides(cfg: Config, overrides: dict[str, Any]) -> Config:
    """A copy of ``cfg`` with dotted-key overrides applied and validated."""
    data = cfg.to_dict()
    keys = valid_keys()
    for key, value in overrides.items():
        if key not in keys:
            raise _unknown(key, keys)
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


def _read_toml(name_or_path: str, relative_to: Path | None = None
               ) -> tuple[dict[str, Any], str, str]:
    """``(data, where, default name)`` of a bundled preset name or a TOML path.

    A relative path in an ``extend`` is taken from the extending file's folder.
    """
    p = Path(name_or_path)
    if relative_to is not None and not p.is_absolute():
        p = relative_to / p
    if name_or_path.endswith(".toml") or p.is_file():
        if not p.is_file():
            raise ConfigError(f"config file not found: {p}")
        text, where, name = p.read_text(), str(p), p.stem
    else:
        entry = preset_dir().joinpath(f"{name_or_path}.toml")
        if not entry.is_file():
            names = [n for n, _ in list_presets()]
            raise ConfigError(f"unknown scenario '{name_or_path}' (see 'telerecon list')"
                              f"{_hint(name_or_path, names)}")
        text, where, name = entry.read_text(), f"preset {name_or_path}", name_or_path
    try:
        return tomllib.loads(text), where, name
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: malformed TOML: {e}") from None


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``: tables merge key by key, any other value replaces."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k),
                                                                            dict) else v
    return out


def _load_data(name_or_path: str, relative_to: Path | None = None,
               chain: tuple[str, ...] = ()) -> tuple[dict[str, Any], str, str]:
    """A preset's tables with its ``extend`` chain resolved: ``(data, where, name)``.

    ``[scenario] extend = "ideal"`` (a preset name or a TOML path) starts from
    that preset: every table it states is merged over the base's, key by key,
    and ``[cases]`` is the base's unless it states its own.  ``name`` and
    ``description`` are never inherited.
    """
    data, where, name = _read_toml(name_or_path, relative_to)
    meta = data.get("scenario", {})
    if not isinstance(meta, dict) or not isinstance(data.get("cases", {}), dict):
        raise ConfigError(f"{where}: [scenario] and [cases] must be tables")
    base_name = meta.get("extend")
    if base_name is None:
        return data, where, name
    if not isinstance(base_name, str):
        raise ConfigError(f"{where}: [scenario] extend must be a preset name or a TOML path")
    if where in chain:
        raise ConfigError(f"{where}: extend goes round in a circle ({' -> '.join(chain)})")
    folder = Path(where).parent if where.endswith(".toml") and Path(where).is_file() else None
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
            raise ConfigError(f"{where}: [cases] '{key}' must be a non-empty list")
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
