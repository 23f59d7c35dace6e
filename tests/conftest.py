import contextlib
import io
from dataclasses import dataclass

import numpy as np
import pytest

from telerecon.config import Config, apply_overrides


@pytest.fixture
def short_cfg() -> Config:
    """The compare setting on a 6 s horizon, without gravity."""
    return apply_overrides(Config(), {"sim.T": 6.0, "sim.gravity": 0.0, "channel.delay": 1.0,
                                      "local.Kp": 1.0})


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@dataclass
class Ran:
    """What ``telerecon ARGS`` did, run in this process: the shape of a CompletedProcess."""

    returncode: int
    stdout: str
    stderr: str


def run_cli(*args: str) -> Ran:
    """``telerecon.cli.main(args)`` in this process, its stdout and stderr captured.

    The command line's contract (status 2 and one stderr line for bad input)
    is ``main``'s; the few tests that need a real process (the exit status as
    the shell sees it, signals, ``python -m telerecon``) start one.
    """
    from telerecon.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return Ran(code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="session")
def cli():
    return run_cli


def assert_observe_chunking_invariant(cfg: Config, remote, chunk: int, method: str) -> None:
    """``method`` observing ``remote`` in one chunk and in chunks of ``chunk`` steps gives the
    same x1, x2 and params bit for bit, and it identified something (its params moved)."""
    from telerecon.engine import observe

    a = observe(cfg, remote)
    b = observe(cfg, remote, chunk=chunk)
    np.testing.assert_array_equal(a.x1[method], b.x1[method])
    np.testing.assert_array_equal(a.x2[method], b.x2[method])
    np.testing.assert_array_equal(a.params[method], b.params[method])
    assert np.any(a.params[method][-1] != a.params[method][0])  # it identified
