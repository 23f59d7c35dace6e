"""The built-in local methods, one module each, and the ``[local]`` table made of their keys.

Each module declares its methods (``STAGES``), its keys (``CONFIG``) and their check
(``validate``) beside its factory; :data:`telerecon.local.registry.BUILT_IN_MODULES`
names them.  Here is what belongs to the local side as a whole: ``local.methods``,
``local.max_age`` and ``local.plugins`` (:class:`LocalHead`, :class:`LocalTail`),
:func:`local_config`, the ``LocalConfig`` class assembled from every module's keys,
and :func:`validate_local`.

Light on purpose: :mod:`telerecon.config` imports this and every stage module, so
none of them imports numpy, numba or MuJoCo at module level; a factory imports
its observer's code when it builds one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

from telerecon.local.registry import PAPER, config_parts, import_plugins, methods
from telerecon.options import ConfigError, cut, hint, opt, shown

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config


@dataclass
class LocalHead:
    """The keys of ``[local]`` listed first: which methods run."""

    methods: list[str] = opt(list(PAPER), "local methods to run (built-in or plug-in names)")


@dataclass
class LocalTail:
    """The keys of ``[local]`` listed last: what every method shares."""

    max_age: float = opt(0.0, "oldest sample an observer uses (s); 0 = twice the worst "
                         "nominal delay + 1 s")
    plugins: list[str] = opt([], "modules to import first; they register plug-in observers")


def local_config() -> type:
    """``LocalConfig``: one dataclass with every stage module's keys, flat, in order.

    It subclasses every part (:class:`LocalHead`, each module's ``CONFIG``,
    :class:`LocalTail`), so its fields are theirs in that order (a dataclass lists
    its bases' fields from the last base of its MRO to the first) and an instance
    is an instance of each part: a stage's factory reads its own keys typed.
    """
    parts = [LocalHead, *(c for c, _ in config_parts()), LocalTail]
    cls = dataclasses.make_dataclass("LocalConfig", [], bases=tuple(reversed(parts)))
    cls.__doc__ = "Local-side observers."
    # pickled (sweeps, Dask) by the name telerecon.config gives it
    cls.__module__ = "telerecon.config"
    return cls


def validate_local(cfg: Config) -> None:
    """Check ``[local]``: its own keys, every stage module's (``validate``), the methods."""
    if cfg.local.max_age < 0:
        raise ConfigError("local.max_age must be non-negative")
    for _, check in config_parts():
        if check is not None:
            check(cfg)
    if not cfg.local.methods:
        raise ConfigError("local.methods must name at least one method")
    _import_plugins(cfg.local.plugins)
    known = methods()
    for m in cfg.local.methods:
        if m not in known:
            raise ConfigError(f"unknown method '{cut(m)}' in local.methods (known: "
                              f"{', '.join(known)}){hint(m, known)}")
    if len(set(cfg.local.methods)) != len(cfg.local.methods):
        raise ConfigError("local.methods lists a method twice")


def _import_plugins(modules: list[str]) -> None:
    """Import ``local.plugins``; any failure is a :class:`ConfigError` naming the module."""
    for mod in modules:
        if not all(part.isidentifier() for part in mod.split(".")):
            raise ConfigError(f"local.plugins: {shown(mod)} is not a module name")
        try:
            import_plugins([mod])
        except ImportError as e:
            why = e.__context__ if e.__context__ is not None else e
            raise ConfigError(f"local.plugins: cannot import {shown(mod)} "
                              f"({cut(str(why))})") from None
        except Exception as e:  # the plug-in's own code failed as it was imported
            raise ConfigError(f"local.plugins: importing {shown(mod)} raised "
                              f"{type(e).__name__}: {cut(str(e))}") from None
