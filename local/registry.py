"""Every local method, built-in or plug-in, as one table of :class:`Stage` records by name.

A stage is anything with the interface of the built-in observers::

    class MyObserver:
        def step(self, received: dict[str, np.ndarray]) -> ObserverChunk: ...

``received`` holds, for a chunk of N steps, ``valid`` (N,) bool, ``age`` (N,)
int steps, ``q``, ``qd``, ``eta_hat``, ``tau_hat`` (N, n); the result holds the
estimates ``x1`` and ``x2`` (N, n).

**Built-in methods** live in ``local/stages/``, one module each (a module may
declare several methods that share their keys, as ``baselines`` does).  A module
declares, beside its code::

    CONFIG = MyConfig           # optional: its keys of [local], a dataclass whose
                                # fields are named as the keys are (local.my_gain)
    def validate(cfg): ...      # optional: raise ConfigError on a bad value
    STAGES = (Stage("my_method", make, color=(0, 114, 178)),)   # make(build) -> stage

and is named once in :data:`BUILT_IN_MODULES`: that line is its registration.
``[local]`` (``telerecon keys``, ``--set``) is assembled from the modules'
``CONFIG`` in that order (:mod:`telerecon.local.stages`).

**Plug-ins** register a factory that gets the scenario's config and the nominal
model (a :class:`robot.Dynamics`)::

    from telerecon.local.registry import register_observer

    @register_observer("smith")
    def make(cfg, model):
        return MyObserver(...)

Registration happens on import.  For sweeps on other processes or a Dask
cluster, name the module in ``local.plugins`` so every worker imports it.
A plug-in has no keys of its own in ``[local]`` (the table is fixed when the
config module is imported); it reads its settings however it likes.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config
    from telerecon.robot import Dynamics

#: the paper's methods (eq. 16, its baseline without torque estimation, the high-gain
#: predictor), which presets run by default
PAPER = ("proposed", "no_torque", "hgp")
#: the naive baselines: hold the received sample, or extrapolate it at constant velocity
#: or constant acceleration (local/baselines.py)
BASELINES = ("hold", "extrapolate", "extrapolate2")

#: The built-in stage modules, each named once: the order of the methods
#: (:data:`BUILT_IN`) and of their keys in ``[local]``.  Adding a built-in method is
#: adding its module to ``local/stages/`` and its line here.
BUILT_IN_MODULES: tuple[str, ...] = (
    "telerecon.local.stages.proposed",  # proposed, no_torque: local.Kp, local.alpha
    "telerecon.local.stages.hgp",  # local.hgp_*
    "telerecon.local.stages.loop",  # no method: local.torque_input, every compiled observer's
    "telerecon.local.stages.cascade",  # local.cascade_*
    "telerecon.local.stages.twin",  # local.twin_Kp, local.assumed_*
    "telerecon.local.stages.adaptive",  # local.adaptive_*
    "telerecon.local.stages.baselines",  # hold, extrapolate, extrapolate2: no keys
)

RGB = tuple[int, int, int]
#: a plug-in's factory: ``factory(cfg, model) -> stage``
Factory = Callable[[Any, Any], Any]


@dataclass(frozen=True)
class Build:
    """What a stage's factory is given: the config, the nominal model, and what the
    live local side overrides (``None``: the scenario's own).

    ``cfg.local`` is an instance of every stage's ``CONFIG`` (``[local]`` is
    assembled from them), so a factory reads its own keys there, typed.
    """

    cfg: Config
    model: Dynamics
    #: the oldest sample the observers use (steps); None: :func:`max_age_steps`
    max_age: int | None = None
    #: what the local side commanded; None: :func:`commanded_reference` of ``cfg``
    reference: Any = None


@dataclass(frozen=True)
class Stage:
    """A local method as the registry holds it.

    Parameters
    ----------
    name : str
        What ``local.methods`` names it by.
    factory : callable
        ``factory(build: Build) -> stage``, the observer for one run.
    config : type or None
        The dataclass of its keys in ``[local]`` (shared by a module's methods).
    validate : callable or None
        ``validate(cfg)`` raises :class:`~telerecon.config.ConfigError` on a bad value
        of its keys; it runs on every config, selected or not, as a key's type check does.
    color : (int, int, int) or None
        Its colour in every plot (0-255 RGB); None: a plug-in's, from its name.
    identifies : bool
        Whether its observer identifies parameters (has ``parameter_names``).
    reads : tuple of str
        The config tables beyond ``[local]`` and the local pipeline's own
        (:data:`telerecon.local.pipeline.READS`) its factory reads, dotted
        (``"controller"``); a plug-in's is None: it gets the whole config.
    plugin : callable or None
        A plug-in's own ``factory(cfg, model)``; None for a built-in.
    """

    name: str
    factory: Callable[[Build], Any]
    config: type | None = None
    validate: Callable[[Config], None] | None = None
    color: RGB | None = None
    identifies: bool = False
    reads: tuple[str, ...] | None = ()
    plugin: Factory | None = None


@functools.cache
def _built_in() -> dict[str, Stage]:
    # loaded on first use, not on import: the stage modules import this one
    out: dict[str, Stage] = {}
    for mod in map(importlib.import_module, BUILT_IN_MODULES):
        for s in getattr(mod, "STAGES", ()):
            out[s.name] = replace(s, config=getattr(mod, "CONFIG", None),
                                  validate=getattr(mod, "validate", None))
    return out


def built_in_stages() -> dict[str, Stage]:
    """Every built-in stage, by name, in :data:`BUILT_IN_MODULES` order."""
    return dict(_built_in())


def config_parts() -> list[tuple[type, Callable[[Config], None] | None]]:
    """``(CONFIG, validate)`` of every built-in module that has keys, in module order."""
    out = []
    for mod in map(importlib.import_module, BUILT_IN_MODULES):
        if getattr(mod, "CONFIG", None) is not None:
            out.append((mod.CONFIG, getattr(mod, "validate", None)))
    return out


#: the plug-ins registered so far, by name
_REGISTRY: dict[str, Stage] = {}


def register_observer(name: str, factory: Factory | None = None):
    """Register ``factory(cfg, model) -> stage`` as the local method ``name``.

    Usable as a call or as a decorator.  Registering a built-in name is an
    error; registering the same factory twice is harmless.
    """
    if name in BUILT_IN:
        raise ValueError(f"{name!r} is a built-in method")

    def add(f: Factory) -> Factory:
        _REGISTRY[name] = Stage(name, lambda b: f(b.cfg, b.model), reads=None, plugin=f)
        return f

    return add if factory is None else add(factory)


def registered_observers() -> dict[str, Factory]:
    """Every plug-in registered so far, by name: its factory."""
    return {n: s.plugin for n, s in _REGISTRY.items() if s.plugin is not None}


def methods() -> tuple[str, ...]:
    """Every method name ``local.methods`` accepts now: the built-ins, then the plug-ins."""
    return (*BUILT_IN, *_REGISTRY)


def stage(name: str) -> Stage | None:
    """The stage ``name`` stands for, built-in or plug-in; None if there is none."""
    return _built_in().get(name) or _REGISTRY.get(name)


def factory(name: str) -> Factory | None:
    """A plug-in's own factory; None for a built-in or an unknown name."""
    s = _REGISTRY.get(name)
    return None if s is None else s.plugin


def import_plugins(modules: list[str]) -> None:
    """Import the modules that register plug-ins; ImportError names the one that failed."""
    for mod in modules:
        try:
            importlib.import_module(mod)
        except ImportError as e:
            raise ImportError(f"local.plugins: cannot import {mod!r} ({e})") from None


# last: the stage modules import this one, and find every name above defined
#: every built-in method: the one list of names the config, the report, the logging and
#: the tests read
BUILT_IN: tuple[str, ...] = tuple(_built_in())
#: the built-in methods whose observers identify parameters (``parameter_names``)
IDENTIFYING: tuple[str, ...] = tuple(n for n, s in _built_in().items() if s.identifies)
