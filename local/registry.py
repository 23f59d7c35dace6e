"""Plug-in local observers: register a factory by name, select it in ``local.methods``.

A plug-in is anything with the stage interface of the built-in observers::

    class MyObserver:
        def step(self, received: dict[str, np.ndarray]) -> ObserverChunk: ...

``received`` holds, for a chunk of N steps, ``valid`` (N,) bool, ``age`` (N,)
int steps, ``q``, ``qd``, ``eta_hat``, ``tau_hat`` (N, n); the result holds the
estimates ``x1`` and ``x2`` (N, n).  The factory gets the scenario's config and
the nominal model (a :class:`robot.Dynamics`)::

    from telerecon.local.registry import register_observer

    @register_observer("smith")
    def make(cfg, model):
        return MyObserver(...)

Registration happens on import.  For sweeps on other processes or a Dask
cluster, name the module in ``local.plugins`` so every worker imports it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

#: the paper's methods (eq. 16, its baseline without torque estimation, the high-gain
#: predictor), which presets run by default
PAPER = ("proposed", "no_torque", "hgp")
#: the naive baselines: hold the received sample, or extrapolate it at constant velocity
#: or constant acceleration (local/baselines.py)
BASELINES = ("hold", "extrapolate", "extrapolate2")
#: every built-in method: the one list of names the config, the report, the logging and
#: the tests read
BUILT_IN = (*PAPER, "cascade", "twin", "adaptive", *BASELINES)
#: the built-in methods whose observers identify parameters (``parameter_names``)
IDENTIFYING = ("adaptive",)

Factory = Callable[[Any, Any], Any]
_REGISTRY: dict[str, Factory] = {}


def register_observer(name: str, factory: Factory | None = None):
    """Register ``factory(cfg, model) -> stage`` as the local method ``name``.

    Usable as a call or as a decorator.  Registering a built-in name is an
    error; registering the same factory twice is harmless.
    """
    if name in BUILT_IN:
        raise ValueError(f"{name!r} is a built-in method")

    def add(f: Factory) -> Factory:
        _REGISTRY[name] = f
        return f

    return add if factory is None else add(factory)


def registered_observers() -> dict[str, Factory]:
    """Every plug-in registered so far, by name."""
    return dict(_REGISTRY)


def methods() -> tuple[str, ...]:
    """Every method name ``local.methods`` accepts now: the built-ins, then the plug-ins."""
    return (*BUILT_IN, *_REGISTRY)


def factory(name: str) -> Factory | None:
    return _REGISTRY.get(name)


def import_plugins(modules: list[str]) -> None:
    """Import the modules that register plug-ins; ImportError names the one that failed."""
    for mod in modules:
        try:
            importlib.import_module(mod)
        except ImportError as e:
            raise ImportError(f"local.plugins: cannot import {mod!r} ({e})") from None
