"""Property: whatever value any key of ``telerecon keys`` gets, through ``--set`` or a TOML
file, a run ends with exit status 0, or with status 2 and one stderr line; never a traceback,
and nothing is left behind in the current directory.

Values of the right and of the wrong types: integers (huge, negative), floats (nan, inf,
huge, subnormal, negative), booleans, strings (unicode, control characters, words the
config knows, 100 000 characters), lists and tables, nested; as TOML or as a bare word.
The runs are ``ideal`` on a 50-step horizon, in process (``main``, as the ``cli``
fixture).  Hypothesis is derandomised: the same examples every run, no database
(``TELERECON_PROPERTY_EXAMPLES=N`` searches N random examples instead).
"""

import contextlib
import functools
import math
import os
import tempfile
import types
import typing

from conftest import run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from telerecon.config import MAX_STEPS, Config, bundled_mjcf, parse_value, valid_keys
from telerecon.local.registry import methods

#: the horizon every example runs on: 50 steps of 1 ms, a delay of 10
BASE = {"sim.T": "0.05", "channel.delay": "0.01"}
#: words the config knows, so random values reach the valid paths too
WORDS = [*methods(), "printed", "k_scaled", "paper", "sines", "analytic", "mujoco", "eta",
         "tau", "held", "predicted", *bundled_mjcf(), "", " ", "true", "nan", "inf", "1e999"]

_numbers = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 2, 10, 0.0, -0.0, 0.001, 0.5, 1e308, -1e308, 5e-324, 2**63,
                     10**400, math.nan, math.inf, -math.inf]),
)
_strings = st.one_of(st.text(max_size=20), st.sampled_from(WORDS),
                     st.just("x" * 100_000), st.just("é\x00\u2028\n\x7f"))
_scalars = st.one_of(_numbers, st.booleans(), _strings)
_values = st.recursive(
    _scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                      st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8)


@functools.cache  # one strategy per annotation: hypothesis validates a new one on each draw
def _typed(typ) -> st.SearchStrategy:
    """Values of the annotation's own type, from ordinary to absurd."""
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if typ is float:
        return st.one_of(st.floats(), st.floats(-10, 10), st.sampled_from([0.0, 1e-3, 0.01]))
    if typ is int:
        return st.one_of(st.integers(), st.integers(-3, 20), st.just(2**63))
    if typ is bool:
        return st.booleans()
    if typ is str:
        return _strings
    if origin is typing.Literal:
        return st.one_of(st.sampled_from(args), _strings)
    if origin in (types.UnionType, typing.Union):
        return st.one_of(*(_typed(a) for a in args))
    if origin is list:
        return st.lists(_typed(args[0]), max_size=4)
    if origin is dict:
        return st.dictionaries(st.one_of(st.text(max_size=6), st.sampled_from(
            ["link_a", "link_b", "forearm"])), _typed(args[1]), max_size=3)
    raise AssertionError(typ)  # pragma: no cover


@functools.cache  # get_type_hints resolves every annotation of the class, on every draw
def _annotation(key: str):
    cls = Config
    *tables, name = key.split(".")
    for t in tables:
        cls = typing.get_type_hints(cls)[t]
    return typing.get_type_hints(cls)[name]


def _toml(v) -> str:
    """``v`` as a TOML value (nan and inf as TOML writes them)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        if v.isprintable() and '"' not in v and "\\" not in v:  # nothing to escape
            return f'"{v}"'
        esc = "".join(c if c.isprintable() and c not in '"\\' else f"\\u{ord(c):04x}"
                      if ord(c) < 0x10000 else f"\\U{ord(c):08x}" for c in v)
        return f'"{esc}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{" + ", ".join(f"{_toml(str(k))} = {_toml(x)}" for k, x in v.items()) + "}"


#: every key of ``telerecon keys``, read from the command itself
KEYS = run_cli("keys", "--names").stdout.split()


def _too_long_to_run(sets: dict[str, str]) -> bool:
    """A valid horizon longer than the test can afford (a long run is no bad input)."""
    try:
        T, dt = (float(parse_value(sets.get(k, d))) for k, d in (("sim.T", "0.05"),
                                                                  ("sim.dt", "0.001")))
        steps = T / dt
    except Exception:  # not numbers: the config refuses them, quickly
        return False
    return math.isfinite(steps) and 200 < steps <= MAX_STEPS


def _check(args: list[str], cwd: str, left: set[str]) -> None:
    with contextlib.chdir(cwd):
        out = run_cli("run", *args)
        assert set(os.listdir(cwd)) == left, sorted(os.listdir(cwd))
    assert "Traceback" not in out.stderr, out.stderr[-3000:]
    assert out.returncode in (0, 2), (out.returncode, out.stderr[-1000:])
    if out.returncode == 2:
        lines = out.stderr.splitlines()
        assert len(lines) == 1, out.stderr[-3000:]
        assert lines[0].startswith("telerecon: error: ")
        assert len(lines[0]) < 1000, lines[0][:300]
        assert out.stdout == ""


#: TELERECON_PROPERTY_EXAMPLES=5000 runs a longer, random search (a soak, not the suite's)
_SOAK = int(os.environ.get("TELERECON_PROPERTY_EXAMPLES", "0"))
SETTINGS = settings(max_examples=_SOAK or 100, deadline=None, derandomize=not _SOAK,
                    database=None, suppress_health_check=[HealthCheck.too_slow])


def test_keys_are_the_configs():
    assert KEYS == valid_keys() and len(KEYS) > 50


@st.composite
def _key_and_value(draw):
    """A key, and a value of its own type (half the time) or of any type."""
    key = draw(st.sampled_from(KEYS))
    return key, draw(st.one_of(_typed(_annotation(key)), _values))


#: one to three keys at once, so that rules between keys (cascade stages and the delay,
#: rate and step, ...) are reached too
_settings_of_keys = st.lists(_key_and_value(), min_size=1, max_size=3)


@SETTINGS
@given(kvs=_settings_of_keys, bare=st.booleans())
def test_any_value_of_any_key_by_set_is_a_run_or_one_line(kvs, bare):
    sets = dict(BASE)
    for key, value in kvs:
        sets[key] = value if bare and isinstance(value, str) else _toml(value)
    if _too_long_to_run(sets):
        return
    args = ["ideal", "--headless", *[a for k, v in sets.items() for a in ("--set", f"{k}={v}")]]
    with tempfile.TemporaryDirectory() as cwd, _no_cache():
        _check(args, cwd, set())


@SETTINGS
@given(kvs=_settings_of_keys)
def test_any_value_of_any_key_in_a_toml_file_is_a_run_or_one_line(kvs):
    lines = {"scenario.extend": '"ideal"', **BASE}
    lines.update((key, _toml(value)) for key, value in kvs)
    if _too_long_to_run(lines):
        return
    with tempfile.TemporaryDirectory() as cwd, _no_cache():
        path = os.path.join(cwd, "s.toml")
        with open(path, "w", encoding="utf-8") as f:
            f.write("".join(f"{k} = {v}\n" for k, v in lines.items()))
        _check([path, "--headless"], cwd, {"s.toml"})


@contextlib.contextmanager
def _no_cache():
    """No remote cache from the environment: it would write files of its own."""
    old = os.environ.pop("TELERECON_CACHE", None)
    try:
        yield
    finally:
        if old is not None:
            os.environ["TELERECON_CACHE"] = old
