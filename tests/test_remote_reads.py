"""What the remote side reads is declared by the remote side (remote/pipeline.py: READS,
FILES), the pipeline is built from that and nothing else, and the cache key that lets
many cases share one plant run is made of exactly it."""

from __future__ import annotations

import dataclasses
import functools
import os
import shutil
import typing

import numpy as np
import pytest

from telerecon.cache import RemoteCache, remote_key
from telerecon.config import Config, apply_overrides, load_scenario
from telerecon.engine import Case, run_cases
from telerecon.remote.pipeline import FILES, READS, RemotePipeline, remote_view

BASE = {"sim.T": 0.5, "channel.delay": 0.1, "local.methods": ["twin", "hold"]}
#: remote configs that take every path of RemotePipeline: a forward packet link, a
#: forward constant delay, a recorded reference, sines, a MuJoCo nominal, a disturbance
REMOTES = {
    "forward_packets": {"channel.forward.jitter": 0.01, "channel.forward.loss": 0.2,
                        "disturbance.amplitude": 0.3},
    "forward_delay": {"channel.forward.delay": 0.05},
    "file": {"reference.kind": "file", "reference.file": "__wave__"},
    "sines_mujoco": {"reference.kind": "sines", "reference.offset": [0.1, 0.2],
                     "reference.amplitude": [0.3, 0.2], "reference.omega": [2.0, 3.0],
                     "reference.phase": [0.0, 1.0], "nominal.backend": "mujoco",
                     "nominal.mass_scale": 1.2},
}


def _wave() -> str:
    from importlib.resources import files

    return str(files("telerecon.scenarios").joinpath("references", "wave.csv"))


def _cfg(over: dict) -> Config:
    over = {k: (_wave() if v == "__wave__" else v) for k, v in over.items()}
    return apply_overrides(Config(), {**BASE, **over})


def _get(obj, path: str):
    return functools.reduce(getattr, path.split("."), obj)


def _replace_at(cfg, path: str, value):
    """A copy of ``cfg`` with the table at dotted ``path`` replaced by ``value``."""
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(cfg, **{head: value})
    return dataclasses.replace(cfg, **{head: _replace_at(getattr(cfg, head), rest, value)})


def _with_new_field(cfg: Config, path: str, value: float):
    """``cfg`` whose table ``path`` has gained a field ``extra`` (a subclass that adds it),
    set to ``value``: what a developer adding a config field does."""
    table = _get(cfg, path)
    cls = dataclasses.make_dataclass(f"{type(table).__name__}Plus",
                                     [("extra", float, dataclasses.field(default=0.0))],
                                     bases=(type(table),))
    fields = {f.name: getattr(table, f.name) for f in dataclasses.fields(table)}
    return _replace_at(cfg, path, cls(**fields, extra=value))


@pytest.mark.parametrize("path", READS)
def test_a_field_added_to_a_table_the_remote_reads_is_in_the_key(path):
    cfg = _cfg({})
    a, b = _with_new_field(cfg, path, 0.0), _with_new_field(cfg, path, 1.0)
    assert remote_key(a) != remote_key(b)
    assert remote_key(a) == remote_key(_with_new_field(cfg, path, 0.0))


@pytest.mark.parametrize("path", ["local", "metrics", "log", "channel"])
def test_a_field_added_where_the_remote_does_not_read_is_not(path):
    cfg = _cfg({})
    assert remote_key(_with_new_field(cfg, path, 0.0)) == remote_key(
        _with_new_field(cfg, path, 1.0)) == remote_key(cfg)


def test_the_measurements_link_and_the_local_side_are_not_in_the_key():
    cfg = _cfg({})
    for over in ({"channel.delay": 0.2}, {"channel.jitter": 0.02, "channel.loss": 0.1},
                 {"local.methods": ["proposed"]}, {"metrics.diverge_threshold": 1.0},
                 {"log.every": 3}):
        assert remote_key(apply_overrides(cfg, over)) == remote_key(cfg), over
    for over in ({"channel.forward.delay": 0.2}, {"channel.forward.jitter": 0.01},
                 {"sim.seed": 3}, {"nominal.m_a": 1.1}, {"smdo.k": 0.2}):
        assert remote_key(apply_overrides(cfg, over)) != remote_key(cfg), over


class _Poison:
    """A config table the remote side must never read."""

    def __init__(self, name: str) -> None:
        object.__setattr__(self, "_name", name)

    def __getattr__(self, attr):
        raise AssertionError(f"the remote side read {self._name}.{attr}, which READS "
                             "does not declare")


@pytest.mark.parametrize("name", REMOTES)
def test_the_remote_pipeline_reads_only_what_it_declares(name):
    """Every table outside READS poisoned, and the channel down to its forward link: the
    pipeline builds and steps (each of its paths), with the unpoisoned run's numbers."""
    cfg = _cfg(REMOTES[name])
    chan = _Poison("channel")
    object.__setattr__(chan, "forward", cfg.channel.forward)
    poisoned = dataclasses.replace(cfg, local=_Poison("local"), metrics=_Poison("metrics"),
                                   log=_Poison("log"), channel=chan)
    a, b = RemotePipeline(cfg).step(cfg.steps), RemotePipeline(poisoned).step(cfg.steps)
    for f in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))


def test_the_view_holds_the_declared_tables_and_nothing_else():
    cfg = _cfg({})
    v = remote_view(cfg)
    for path in READS:
        assert _get(v, path) is _get(cfg, path)
    for missing in ("local", "metrics", "log", "channel.delay", "channel.jitter"):
        with pytest.raises(AttributeError):
            _get(v, missing)


def test_every_text_field_the_remote_reads_is_a_declared_file():
    """A plain string in a table the remote reads can only be a name or a path: if it
    names a file, the file's content belongs in the key.  So every one is in FILES (a
    new ``nominal.mjcf`` cannot be added without its content keyed)."""
    text = []
    for path in READS:
        for name, typ in typing.get_type_hints(type(_get(Config(), path))).items():
            if typ is str:
                text.append(f"{path}.{name}")
    assert text and sorted(text) == sorted(FILES)


def test_an_edited_robot_file_is_another_key(tmp_path):
    from telerecon.robot import resolve_mjcf

    mjcf = tmp_path / "arm.xml"
    shutil.copy(resolve_mjcf("two_link_arm.xml"), mjcf)
    cfg = _cfg({"robot.mjcf": str(mjcf)})
    k = remote_key(cfg)
    mjcf.write_text(mjcf.read_text().replace("<mujoco", "<mujoco ", 1))
    assert remote_key(cfg) != k


def test_a_forward_delay_case_list_equals_its_single_runs_in_either_order(tmp_path):
    """The defect this file guards: cases that differed only in channel.forward shared the
    first case's plant, so the numbers depended on the order of the cases."""
    single = {v: run_cases([Case("", {}, _cfg({"sim.T": 3.0, "channel.forward.delay": v}))],
                           keep=False)[0].metrics for v in (0.0, 1.0)}
    assert single[0.0]["twin"]["ise_q"] != single[1.0]["twin"]["ise_q"]
    for order in ([0.0, 1.0], [1.0, 0.0]):
        for cache in (None, RemoteCache(tmp_path / "c")):
            res = run_cases([Case("", {}, _cfg({"sim.T": 3.0, "channel.forward.delay": v}))
                             for v in order], cache=cache, keep=False)
            for v, r in zip(order, res, strict=True):
                assert r.metrics == single[v], (order, v, cache)


def test_the_preset_form_of_the_defect(cli, tmp_path):
    """The issue's own commands, in both orders, as TOML files with [cases]."""
    outs = {}
    for order in ("[0.0, 1.0]", "[1.0, 0.0]"):
        f = tmp_path / f"fwd{order[1]}.toml"
        f.write_text('[scenario]\nextend = "ideal"\n[sim]\nT = 3.0\n[local]\n'
                     f'methods = ["twin"]\n[cases]\n"channel.forward.delay" = {order}\n')
        import json

        r = cli("run", str(f), "--headless", "--json")
        assert r.returncode == 0, r.stderr
        for c in json.loads(r.stdout)["cases"]:
            outs.setdefault(c["label"], []).append(c["metrics"]["twin"]["ise_q"])
    for label, v in outs.items():
        alone = load_scenario("ideal", {"sim.T": 3.0, "local.methods": ["twin"],
                                        "channel.forward.delay": float(label.split("=")[1])})
        want = run_cases([Case("", {}, alone.config)], keep=False)[0].metrics["twin"]["ise_q"]
        assert v == [want, want], label


def test_a_disk_cache_of_other_code_is_not_replayed(tmp_path, monkeypatch):
    """The key holds a digest of the remote's code and of MuJoCo's, numpy's and numba's
    versions: a trajectory cached by another version is simulated again."""
    from telerecon.remote import pipeline

    cfg = _cfg({})
    run_cases([Case("", {}, cfg)], cache=RemoteCache(tmp_path))
    assert run_cases([Case("", {}, cfg)], cache=RemoteCache(tmp_path))[0].remote_source == "disk"
    monkeypatch.setattr(pipeline, "code_digest", lambda: "other code")
    assert run_cases([Case("", {}, cfg)],
                     cache=RemoteCache(tmp_path))[0].remote_source == "simulated"
    assert len(os.listdir(tmp_path)) == 2


def test_a_lagged_reference_is_the_commands_the_remote_receives():
    """Commands are ticks: the remote at tick k holds the one sent at tick k - L (the
    newest that has arrived), evaluated at that tick's own time, as the live remote does."""
    from telerecon.remote.reference import LaggedReference, PaperReference

    ref, dt = PaperReference(0.02, 60.0, 0.5, 0.2), 0.001
    k = np.arange(3000)
    t = k * dt
    for lag, held in ((0.2, 200), (0.2005, 201)):  # 0.2005 s arrives during tick 200.5
        got = LaggedReference(ref, lag, dt)(t)
        want = ref(np.maximum(k - held, 0) * dt)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
    # k dt - lag is another float than (k - L) dt at about a third of the ticks
    assert np.mean(t[200:] - 0.2 != (k[200:] - 200) * dt) > 0.2
    # without a tick it is the continuous signal seen late
    q, _ = LaggedReference(ref, 0.2)(np.array([1.0]))
    assert q[0, 1] == ref(np.array([0.8]))[0][0, 1]
