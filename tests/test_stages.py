"""Stages own their config: every built-in method (local/stages/) and link model
(channel/links/) is one registry record with its keys, checks, factory and colour,
and ``[local]`` and a link's table are assembled from those keys."""

from __future__ import annotations

import dataclasses
import sys
import textwrap

import numpy as np
import pytest

from telerecon import palette
from telerecon.channel import ConstantDelay, PacketChannel
from telerecon.channel.links import LINK_MODULES, ChannelConfig, LinkConfig, links, make_channel
from telerecon.config import Config, ConfigError, LocalConfig, apply_overrides, describe_keys
from telerecon.engine import Case, run_cases
from telerecon.local import registry
from telerecon.local.pipeline import READS, LocalPipeline, make_observer, reads
from telerecon.local.registry import BUILT_IN, BUILT_IN_MODULES, stage
from telerecon.local.stages import LocalHead, LocalTail
from telerecon.remote.pipeline import RemotePipeline
from telerecon.robot.nominal import build_nominal

SHORT = {"sim.T": 0.3, "channel.delay": 0.05}


def _fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def test_every_built_in_method_is_a_registered_stage():
    # (a built-in added later follows these: a new one is its module and its line only)
    assert BUILT_IN[:9] == ("proposed", "no_torque", "hgp", "cascade", "twin", "adaptive",
                            "hold", "extrapolate", "extrapolate2")
    assert registry.IDENTIFYING[:1] == ("adaptive",)
    local = Config().local
    for name in BUILT_IN:
        s = stage(name)
        assert s is not None and s.name == name and callable(s.factory), name
        assert s.plugin is None and registry.factory(name) is None, name
        if s.color is not None:  # else one from its name, as a plug-in's
            assert palette.method_color(name) == s.color, name
        assert s.reads is not None and "local" not in s.reads, name
        if s.config is not None:  # its keys are [local]'s, and [local] is one of it
            assert dataclasses.is_dataclass(s.config), name
            assert set(_fields(s.config)) <= set(_fields(LocalConfig)), name
            assert isinstance(local, s.config), name
    assert all(stage(n).color is not None for n in BUILT_IN[:9])
    # the ones that check their keys, each beside its code
    assert {n for n in BUILT_IN if stage(n).validate is not None} >= {"cascade", "twin",
                                                                      "adaptive"}


def test_local_is_its_own_keys_then_every_module_in_order_then_the_shared_tail():
    parts = [LocalHead, *(c for c, _ in registry.config_parts()), LocalTail]
    assert _fields(LocalConfig) == [f for p in parts for f in _fields(p)]
    # proposed, hgp, loop, cascade, twin, adaptive first; the baselines have no keys
    assert [c.__name__ for c, _ in registry.config_parts()][:6] == [
        "ProposedConfig", "HgpConfig", "LoopConfig", "CascadeConfig", "TwinConfig",
        "AdaptiveConfig"]
    meaning = {k.key: k.meaning for k in describe_keys()}
    for p in parts:  # each field's meaning is its part's
        for f in dataclasses.fields(p):
            assert meaning[f"local.{f.name}"] == f.metadata["doc"]


@pytest.mark.parametrize("key,value,message", [
    ("local.cascade_stages", 0, "local.cascade_stages must be at least 1, got 0"),
    ("local.assumed_kp", -1.0, "local.assumed_kp must be finite and non-negative, got -1.0"),
    ("local.adaptive_every", 0, "local.adaptive_every must be at least 1, got 0"),
    ("local.max_age", -1.0, "local.max_age must be non-negative"),
    ("channel.loss", 1.0, "channel.loss must be in [0, 1), got 1.0"),
    ("channel.forward.duplicate", 2.0, "channel.forward.duplicate must be in [0, 1], got 2.0"),
    ("channel.forward.delay", -1.0, "channel.forward.delay must be non-negative, got -1.0"),
    ("channel.delay", 0.0505, "channel.delay (0.0505 s) must be a multiple of sim.dt"),
])
def test_each_stage_checks_its_own_keys_with_the_messages_they_always_had(key, value, message):
    with pytest.raises(ConfigError) as e:
        apply_overrides(Config(), {**SHORT, key: value})
    assert message in str(e.value)


def test_a_commands_link_takes_any_constant_delay_the_measurements_link_whole_steps():
    assert apply_overrides(Config(), {**SHORT, "channel.forward.delay": 0.0505})
    assert ChannelConfig.whole_steps and not Config().channel.forward.whole_steps


@pytest.mark.parametrize("name,kind", [
    ("proposed", "Observer"), ("no_torque", "Observer"), ("hgp", "Observer"),
    ("twin", "Observer"), ("cascade", "HeldCascade"), ("adaptive", "AdaptiveTwin"),
    ("hold", "Extrapolation"), ("extrapolate", "Extrapolation"),
    ("extrapolate2", "Extrapolation")])
def test_each_factory_builds_its_observer(name, kind):
    cfg = apply_overrides(Config(), {**SHORT, "local.methods": [name]})
    obs = make_observer(name, cfg, build_nominal(cfg))
    assert type(obs).__name__ == kind
    if kind == "Observer":
        assert obs.method == name


def test_an_unknown_method_is_a_value_error():
    with pytest.raises(ValueError, match="unknown local method 'nope'"):
        make_observer("nope", Config(), None)


def test_every_link_model_is_registered_and_a_link_is_their_keys():
    assert [lk.name for lk in links()][-2:] == ["delay", "packets"]
    assert len(LINK_MODULES) == len(links())
    for lk in links():
        assert dataclasses.is_dataclass(lk.config) and lk.validate is not None, lk.name
        assert callable(lk.factory) and callable(lk.accepts), lk.name
    assert _fields(LinkConfig) == [f for lk in links() for f in _fields(lk.config)]
    assert _fields(ChannelConfig) == [*_fields(LinkConfig), "forward"]
    rng = np.random.default_rng(0)
    exact = Config().channel.link_model(0.001)
    assert isinstance(make_channel(exact, 0.001, 10, rng), ConstantDelay)
    jitter = apply_overrides(Config(), {"channel.jitter": 0.01}).channel.link_model(0.001)
    assert isinstance(make_channel(jitter, 0.001, 10, rng), PacketChannel)


class _Poison:
    """A config table the local side must never read."""

    def __init__(self, name: str) -> None:
        object.__setattr__(self, "_name", name)

    def __getattr__(self, attr):
        raise AssertionError(f"the local side read {self._name}.{attr}, which it does not "
                             "declare")


@pytest.mark.parametrize("methods", [["hold", "proposed", "hgp"], list(BUILT_IN)])
def test_the_local_pipeline_reads_only_what_its_stages_declare(methods):
    """Every table outside :func:`reads` poisoned: the local side builds and steps, with
    the unpoisoned run's numbers."""
    cfg = apply_overrides(Config(), {**SHORT, "local.methods": methods,
                                     "channel.jitter": 0.005})
    declared = reads(methods)
    assert declared[:len(READS)] == READS
    others = {f.name: _Poison(f.name) for f in dataclasses.fields(cfg)
              if f.name not in declared}
    assert {"disturbance", "sensor", "metrics", "log"} <= set(others)
    if methods[0] == "hold":
        assert {"controller", "reference"} <= set(others)
    poisoned = dataclasses.replace(cfg, **others)
    rc = RemotePipeline(cfg).step(cfg.steps)
    a, b = LocalPipeline(cfg).step(rc), LocalPipeline(poisoned).step(rc)
    for m in methods:
        np.testing.assert_array_equal(a.x1[m], b.x1[m])
        np.testing.assert_array_equal(a.x2[m], b.x2[m])


TOY = '''
"""A toy observer in one file: the received sample, held, times a gain of one."""
import numpy as np

from telerecon.local import ObserverChunk, register_observer


class HeldTimesOne:
    def __init__(self, cfg, model):
        self.x0, self.xd0 = np.asarray(cfg.sim.q0, float), np.asarray(cfg.sim.qd0, float)

    def step(self, received):
        ok = received["valid"][:, None]
        return ObserverChunk(x1=1.0 * np.where(ok, received["q"], self.x0),
                             x2=1.0 * np.where(ok, received["qd"], self.xd0))


register_observer("toy_held", HeldTimesOne)
'''


def test_an_observer_in_one_file_runs_end_to_end(tmp_path, monkeypatch):
    """A plug-in module, named in local.plugins, runs through the engine beside the
    built-ins: with a gain of one it is ``hold`` bit for bit."""
    (tmp_path / "toy_stage.py").write_text(textwrap.dedent(TOY))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.delitem(sys.modules, "toy_stage", raising=False)
    cfg = apply_overrides(Config(), {**SHORT, "local.plugins": ["toy_stage"],
                                     "local.methods": ["hold", "toy_held"]})
    assert "toy_held" in registry.methods() and stage("toy_held").reads is None
    assert reads(cfg.local.methods) is None  # a plug-in gets the whole config
    res = run_cases([Case("", {}, cfg)])[0]
    np.testing.assert_array_equal(res.local.x1["toy_held"], res.local.x1["hold"])
    assert res.metrics["toy_held"]["ise_q"] == res.metrics["hold"]["ise_q"]
    assert palette.method_color("toy_held") in palette.PLUGIN_COLORS


#: what a stage or link module may import at module level: importing the config
#: imports every one of them, and that stays free of numpy, numba and MuJoCo
LIGHT = ("__future__", "collections", "dataclasses", "functools", "importlib", "math",
         "typing", "telerecon.options", "telerecon.local.registry", "telerecon.local.stages",
         "telerecon.channel.links")


@pytest.mark.parametrize("module", [*BUILT_IN_MODULES, "telerecon.local.stages",
                                    *LINK_MODULES, "telerecon.channel.links",
                                    "telerecon.channel.links.registry"])
def test_stage_and_link_modules_import_nothing_heavy_at_module_level(module):
    import ast
    import importlib

    tree = ast.parse(open(importlib.import_module(module).__file__).read())
    for node in tree.body:  # module level only: an `if TYPE_CHECKING:` block is not run
        if isinstance(node, ast.Import | ast.ImportFrom):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module])
            for name in names:
                assert name.startswith(LIGHT), f"{module} imports {name} at module level"
