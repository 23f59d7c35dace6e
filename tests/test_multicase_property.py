"""Property: every case of a multi-case run equals the same case run alone, bit for bit, in
every metric, whatever the other cases are: side by side in one run (in either order), as a
sweep's tasks, and through the remote cache (in memory and on disk).

A grid of two or three values over one or two keys of ``telerecon keys`` (any table:
channel.forward, the SMDO, the nominal model, the local side...), values drawn from each
key's type and a range where it runs; a combination the config refuses is left out, as a
sweep leaves it out as a failed row.  Hypothesis is derandomised, without a database;
``TELERECON_MULTICASE_EXAMPLES=N`` searches N random examples instead (the soak).

It guards every "simulate once, observe many" shortcut at once: the engine's grouping of
cases by remote key, RemoteReplay, the sweep's tasks, the cache's files.  A key the remote
reads but the remote key leaves out makes two cases share a plant they must not.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import tempfile
import typing
from importlib.resources import files
from pathlib import Path

import pytest
from conftest import run_cli
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from telerecon import sweeps as sw
from telerecon.cache import RemoteCache
from telerecon.config import Config, ConfigError, Scenario, apply_overrides, bundled_mjcf
from telerecon.engine import Case, run_cases
from telerecon.local.registry import BUILT_IN

#: every key of ``telerecon keys``, read from the command itself
KEYS = run_cli("keys", "--names").stdout.split()

WAVE = str(files("telerecon.scenarios").joinpath("references", "wave.csv"))
#: a second recorded reference (the first one's angles scaled), removed at exit
_TMP = tempfile.TemporaryDirectory(prefix="telerecon-multicase-")
WAVE_B = os.path.join(_TMP.name, "wave_b.csv")
with open(WAVE_B, "w") as _f:
    _f.write("t,q_r0,q_r1\n")
    for _t in range(41):
        _f.write(f"{_t * 0.05:.2f},{0.1 + 0.02 * _t:.4f},{0.1 - 0.01 * _t:.4f}\n")
#: the local side's own model files (nominal.mjcf), copies removed at exit: the two-link
#: arm in other bytes (its nominal masses and lengths are nominal.m_a ... l_b) and arm3
#: with link2 heavier; on the other arm each is refused (another joint count)
NOMINAL_B = []
for _name, _old, _new in (("two_link_arm.xml", 'name="link_b"', 'name="link_b" '),
                          ("arm3.xml", 'mass="0.7"', 'mass="0.9"')):
    NOMINAL_B.append(os.path.join(_TMP.name, f"nominal_{_name}"))
    with open(NOMINAL_B[-1], "w") as _f:
        _f.write(files("telerecon.assets").joinpath(_name).read_text().replace(_old, _new, 1))
#: what the drawn keys vary around: the two-link arm and the three-link (MuJoCo nominal),
#: 300 steps each, every built-in method
BASES = {
    "two_link": {"sim.T": 0.3, "channel.delay": 0.05, "sim.gravity": 9.81,
                 "disturbance.amplitude": 0.2, "local.methods": list(BUILT_IN)},
    "arm3": {"robot.mjcf": "arm3.xml", "sim.T": 0.3, "sim.q0": [0.2, 0.3, 0.1],
             "sim.qd0": [0.0, 0.0, 0.0], "controller.kp": [60.0, 40.0, 20.0],
             "controller.kd": [10.0, 6.0, 3.0], "reference.kind": "sines",
             "reference.offset": [0.2, 0.3, 0.1], "reference.amplitude": [0.6, 0.5, 0.4],
             "reference.omega": [2.0, 3.0, 4.5], "reference.phase": [0.0, 0.0, 0.0],
             "nominal.backend": "mujoco", "channel.delay": 0.05, "local.Kp": 1.0,
             "local.methods": list(BUILT_IN)},
}
BASE_CFG = {name: apply_overrides(Config(), over) for name, over in BASES.items()}

_gain = st.floats(0.5, 60.0)


def _joints(n: int, lo: float, hi: float) -> st.SearchStrategy:
    return st.lists(st.floats(lo, hi), min_size=n, max_size=n)


def _link(prefix: str) -> dict[str, st.SearchStrategy]:
    """A link's keys (the measurements' or the forward one)."""
    return {f"{prefix}.delay": st.sampled_from([0.0, 0.01, 0.02, 0.05, 0.1]),
            f"{prefix}.delay_amplitude": st.sampled_from([0.0, 0.01, 0.03]),
            f"{prefix}.delay_frequency": st.sampled_from([0.0, 2.0, 10.0]),
            f"{prefix}.jitter": st.sampled_from([0.0, 0.005, 0.02]),
            f"{prefix}.loss": st.sampled_from([0.0, 0.1, 0.4]),
            f"{prefix}.loss_burst": st.sampled_from([1.0, 3.0]),
            f"{prefix}.duplicate": st.sampled_from([0.0, 0.2]),
            f"{prefix}.rate": st.sampled_from([0.0, 100.0, 250.0, 500.0])}


def _ranged(n: int) -> dict[str, st.SearchStrategy]:
    """Keys whose valid and affordable values are narrower than their type's."""
    gain = st.one_of(_gain, _joints(n, 0.5, 60.0))
    return {
        "sim.T": st.sampled_from([0.2, 0.3, 0.4]),
        "sim.dt": st.sampled_from([0.001, 0.002, 0.0005]),
        "sim.gravity": st.floats(0.0, 12.0),
        "sim.seed": st.integers(0, 2**40),
        "sim.q0": _joints(n, -0.5, 0.5), "sim.qd0": _joints(n, -0.5, 0.5),
        "robot.mjcf": st.sampled_from(bundled_mjcf()),
        "controller.kp": gain, "controller.kd": st.one_of(st.floats(0.5, 15.0),
                                                          _joints(n, 0.5, 15.0)),
        "reference.file": st.sampled_from([WAVE, WAVE_B]),
        "reference.offset": _joints(n, -0.5, 0.5), "reference.amplitude": _joints(n, 0, 0.6),
        "reference.omega": _joints(n, 0.1, 5.0), "reference.phase": _joints(n, 0.0, 3.0),
        "reference.ramp_rate": st.floats(0.0, 2.0), "reference.ramp_end": st.floats(0.0, 1.0),
        "reference.amplitude_b": st.floats(0.0, 1.0), "reference.omega_b": st.floats(0, 10.0),
        "disturbance.amplitude": st.floats(0.0, 2.0),
        **{f"smdo.lambda{i}": st.floats(0.01, 50.0) for i in range(1, 6)},
        "smdo.k": st.floats(0.01, 2.0),
        "sensor.q_noise": st.sampled_from([0.0, 1e-5, 1e-4, 1e-3]),
        "sensor.qd_noise": st.sampled_from([0.0, 1e-3, 1e-2]),
        "sensor.resolution": st.sampled_from([0.0, 2 * math.pi / 2**17, 1e-3]),
        "sensor.velocity_cutoff": st.floats(5.0, 400.0),
        **_link("channel"), **_link("channel.forward"),
        "nominal.mjcf": st.sampled_from(["", *bundled_mjcf(), *NOMINAL_B]),
        "nominal.mass_scale": st.floats(0.5, 1.5),
        "nominal.body_mass_scale": st.dictionaries(
            st.sampled_from(["link_a", "link_b", "link1", "link2", "link3"]),
            st.floats(0.5, 1.5), max_size=2),
        **{f"nominal.{k}": st.floats(0.3, 2.0) for k in ("m_a", "m_b", "l_a", "l_b")},
        "local.methods": st.lists(st.sampled_from(list(BUILT_IN)), min_size=1, max_size=4,
                                  unique=True),
        "local.Kp": st.one_of(st.floats(0.1, 30.0), _joints(n, 0.1, 30.0)),
        "local.alpha": st.floats(0.0, 2.0), "local.hgp_theta": st.floats(0.05, 1.0),
        "local.hgp_c1": st.floats(0.5, 3.0), "local.hgp_c2": st.floats(0.5, 3.0),
        "local.cascade_stages": st.integers(1, 12), "local.twin_Kp": st.floats(0.0, 5.0),
        "local.assumed_kp": st.one_of(st.just([]), gain),
        "local.assumed_kd": st.one_of(st.just([]), st.floats(0.5, 15.0)),
        "local.adaptive_gain": st.floats(0.0, 1000.0),
        "local.adaptive_forgetting": st.floats(0.99, 1.0),
        "local.adaptive_every": st.integers(1, 30), "local.adaptive_filter": st.floats(1, 60),
        "local.max_age": st.floats(0.0, 0.5),
        "local.plugins": st.sampled_from([[], ["telerecon.scenarios.plugin_smith"]]),
        "metrics.diverge_threshold": st.floats(0.01, 4.0),
        "log.every": st.integers(1, 20),
    }


def _annotation(key: str):
    cls: typing.Any = Config
    *tables, name = key.split(".")
    for t in tables:
        cls = typing.get_type_hints(cls)[t]
    return typing.get_type_hints(cls)[name]


def _by_type(key: str, cfg: Config, n: int) -> st.SearchStrategy:
    """A key with no range above (a new one): values of its own type near its default."""
    typ = _annotation(key)
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    default = cfg
    for part in key.split("."):
        default = getattr(default, part)
    if origin is typing.Literal:
        return st.sampled_from(args)
    if typ is bool:
        return st.booleans()
    if typ is int:
        return st.integers(0, 2 * abs(default) + 2)
    if typ is float:
        return st.floats(0.0, 2 * abs(default) if default else 1.0)
    if origin is list and args[0] is float:
        return _joints(n, 0.0, 1.0)
    return st.just(default)


def _values(key: str, base: str) -> st.SearchStrategy:
    cfg = BASE_CFG[base]
    n = len(cfg.sim.q0)
    ranged = _ranged(n)
    one = ranged[key] if key in ranged else _by_type(key, cfg, n)
    # a key of one possible value (a new text key) is one value: the other key varies
    few = 1 if isinstance(one, st.SearchStrategy) and repr(one).startswith("just(") else 2
    return st.lists(one, min_size=few, max_size=3 if few == 2 else 1,
                    unique_by=lambda v: json.dumps(v))


@st.composite
def grids(draw) -> tuple[str, dict[str, list]]:
    base = draw(st.sampled_from(sorted(BASES)))
    keys = draw(st.lists(st.sampled_from(KEYS), min_size=1, max_size=2, unique=True))
    return base, {k: draw(_values(k, base)) for k in keys}


def _canon(metrics: dict) -> str:
    """Every metric, its floats as their exact repr: equal strings are equal bits."""
    return json.dumps(metrics, sort_keys=True)


def _alone(cfg: Config) -> dict | None:
    """The case run by itself (None if it cannot be built: a row's error in a sweep)."""
    try:
        return run_cases([Case("", {}, cfg)])[0].metrics
    except ConfigError:
        return None


def _check_grid(base: str, grid: dict[str, list]) -> int:
    """Run the grid every way; return how many valid cases it had."""
    cases = []
    for values in itertools.product(*grid.values()):
        over = dict(zip(grid, values, strict=True))
        try:
            cfg = apply_overrides(BASE_CFG[base], over)
        except ConfigError:
            continue
        cases.append((over, cfg))
    alone = {i: _alone(cfg) for i, (_, cfg) in enumerate(cases)}
    good = [i for i, m in alone.items() if m is not None]
    if len(good) < 2:
        return len(good)
    want = {i: _canon(alone[i]) for i in good}
    side = [Case(str(i), cases[i][0], cases[i][1]) for i in good]
    with tempfile.TemporaryDirectory() as tmp:
        runs = {
            "side by side": (good, run_cases(side, keep=False)),
            "reversed, kept": (good[::-1], run_cases(side[::-1])),
            "reversed, cache": (good[::-1], run_cases(side[::-1], cache=RemoteCache(tmp))),
        }
        # a new cache on the same folder: every plant comes from its files
        disk = run_cases(side, cache=RemoteCache(tmp), keep=False)
        assert {r.remote_source for r in disk} == {"disk"}
        runs["from disk"] = (good, disk)
        # one case at a time through one cache: each replays what the others left
        shared = RemoteCache(keep=8)
        runs["one by one, shared cache"] = (
            good, [run_cases([c], cache=shared)[0] for c in side])
        for how, (order, res) in runs.items():
            for i, r in zip(order, res, strict=True):
                assert _canon(r.metrics) == want[i], (how, base, cases[i][0])
        _check_sweep(base, grid, [cases[i] for i in good], [alone[i] for i in good],
                     Path(tmp) / "sweep")
    return len(good)


def _check_sweep(base: str, grid: dict[str, list], cases, alone, out: Path) -> None:
    """The grid as a sweep, its tasks run in this process: each row is its case's.

    The tasks are what is guarded here (the cases grouped by remote key, a row per
    method); that a pool worker's rows are the ones run in process is
    tests/test_sweep.py's, once, rather than a pool started per example."""
    sc = Scenario(base, "", BASE_CFG[base])
    tasks = sw.group(sw.expand(sc, grid, None))
    swept = sw.swept_keys(sc, grid, None)
    store = sw.ResultStore(out, sw.manifest(base, {}, grid, None))
    sw.run_sweep(tasks, swept, sc.config.local.methods, store, workers=1)
    rows = {}
    for r in sw.read_results(out).to_pylist():
        rows.setdefault(r["case_id"], {})[r["method"]] = r
    for (over, _cfg), metrics in zip(cases, alone, strict=True):
        got = rows[sw._case_id(over)]
        for m in _cfg.local.methods:
            row, met = got[m], metrics[m]
            assert row["status"] != "failed", (over, m, row["error"])
            for col in sw.METRIC_COLUMNS:
                assert _same(row[col], met.get(col)), ("sweep", base, over, m, col)
            for col in sw.SMDO_COLUMNS:
                assert _same(row[col], metrics["smdo"][col]), ("sweep", base, over, col)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return json.dumps(a) == json.dumps(b)


_SOAK = int(os.environ.get("TELERECON_MULTICASE_EXAMPLES", "0"))


@pytest.mark.slow  # 12 grids x 6 ways of running them: 5-9 s, the slowest in-process test
@settings(max_examples=_SOAK or 12, derandomize=not _SOAK, database=None, deadline=None,
          suppress_health_check=list(HealthCheck))
@given(grids())
def test_every_case_of_a_multi_case_run_equals_its_single_run(grid):
    base, values = grid
    n = _check_grid(base, values)
    event(f"{'compared' if n >= 2 else 'fewer than two valid cases'}")
    for key in values:
        event(f"table {key.rsplit('.', 1)[0]}")


def test_the_property_reaches_the_keys_of_the_defect():
    """The grids above include the forward link, and on it the cases differ: the example
    the old remote key got wrong (cases that shared the first one's plant)."""
    n = _check_grid("two_link", {"channel.forward.delay": [0.0, 0.05],
                                 "channel.forward.jitter": [0.0, 0.01]})
    assert n == 4
    a, b = (_alone(apply_overrides(BASE_CFG["two_link"], {"channel.forward.delay": v}))
            for v in (0.0, 0.05))
    assert _canon(a) != _canon(b)
