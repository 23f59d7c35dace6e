"""telerecon: reconstruct a remote robot's present state from delayed measurements.

    import telerecon as tr

    sc = tr.scenario("compare", {"sim.gravity": 0.0})   # a preset, a TOML path or a Config
    res = tr.run(sc)[0]                                  # one CaseResult per case
    res.metrics["proposed"]["ise_q"], res.local.x1["proposed"]
    tr.run(sc, viewer=tr.Viewer(save="compare.rrd"))     # the same run, logged to Rerun
    tr.sweep(sc, {"channel.delay": [0.5, 1.0]}, out="results/api_sweep.parquet")

The data flow has one subpackage per stage: ``telerecon.remote`` (plant, PD
law, SMDO), ``telerecon.channel`` (the link), ``telerecon.local`` (the
observers), on the models of ``telerecon.robot``.  The engine that wires them
(``engine``, ``config``, ``metrics``, ``sweep``, ``rrlog``) and the front ends
(``api``, ``cli``) sit above; ``telerecon.scenarios`` is content: presets,
the paper's scripts, the report's plan.

The public names are loaded on first use, so ``import telerecon`` (and
``telerecon list``) does not pay for MuJoCo, numba or Rerun.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from telerecon._lazy import lazy_names

#: public name -> the module that defines it
_PUBLIC = {
    "run": "telerecon.api",
    "scenario": "telerecon.api",
    "sweep": "telerecon.api",
    "Viewer": "telerecon.api",
    "add_viewer_args": "telerecon.api",
    "viewer_from_args": "telerecon.api",
    "script_args": "telerecon.api",
    "CaseResult": "telerecon.engine",
    "Config": "telerecon.config",
    "ConfigError": "telerecon.config",
    "Scenario": "telerecon.config",
    "register_observer": "telerecon.local.registry",
    "registered_observers": "telerecon.local.registry",
    "methods": "telerecon.local.registry",
    "OnlineLocal": "telerecon.local.online",
}

__all__ = ["CaseResult", "Config", "ConfigError", "OnlineLocal", "Scenario", "Viewer",
           "__version__", "add_viewer_args", "methods", "register_observer",
           "registered_observers", "run", "scenario", "script_args", "sweep", "viewer_from_args"]

_public = lazy_names(__name__, _PUBLIC)


def __getattr__(name: str):
    if name == "__version__":  # importlib.metadata costs 30 ms: only when asked
        from importlib.metadata import PackageNotFoundError, version

        try:
            v = version("telerecon")
        except PackageNotFoundError:  # pragma: no cover - a source tree never installed
            v = "0+unknown"
        globals()["__version__"] = v
        return v
    return _public(name)

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.api import (
        Viewer,
        add_viewer_args,
        run,
        scenario,
        script_args,
        sweep,
        viewer_from_args,
    )
    from telerecon.config import Config, ConfigError, Scenario
    from telerecon.engine import CaseResult
    from telerecon.local.online import OnlineLocal
    from telerecon.local.registry import methods, register_observer, registered_observers


def __dir__() -> list[str]:
    return sorted(__all__)
