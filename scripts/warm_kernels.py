"""Compile every cached numba kernel once, into numba's disk cache (``make bytecode``).

    python scripts/warm_kernels.py

numba keys each kernel's cache entry on its source file (path, modification
time, size) and the argument types, and recompiles by itself whenever one of
them changes: warming it here only moves the first compilation out of the first
process that would have paid it (in ``make test`` each test worker, and every
process a test starts before a worker has written the cache).  Every preset runs
for a fraction of a second (each observer, plant, link and arm its presets use),
then the adaptive method on the two-link arm and a saved recording.
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from telerecon.config import list_presets, load_scenario
from telerecon.engine import run_scenario

SHORT = {"sim.T": 0.3, "channel.delay": 0.1}


def _warm_remote_tick(cfg) -> None:
    """The live remote's fused tick and its compiled tick loop (remote/tick.py), which no
    batch run calls."""
    from telerecon.remote.live import RemoteNode
    from telerecon.remote.pipeline import RemotePipeline, sent_reference

    pipe = RemotePipeline(cfg)
    if pipe.one_tick:
        q, qd = sent_reference(cfg)(np.zeros(1))
        pipe.step_one(q[0], qd[0])
        node = RemoteNode(cfg, ("127.0.0.1", 0), ("127.0.0.1", 9))
        if node._loop is not None:
            node._loop.warm()
        node.close()


def _warm_relay(cfg) -> None:
    """The link's compiled real-time loop (channel/relay.py), loaded as it is made."""
    from telerecon.channel.relay import Relay

    Relay(cfg, (("127.0.0.1", 0), ("127.0.0.1", 9)), (("127.0.0.1", 0), ("127.0.0.1", 9))
          ).close()


def main() -> int:
    t0 = time.perf_counter()
    for name, _ in list_presets():
        try:
            scen = load_scenario(name, SHORT)
        except Exception as e:  # noqa: BLE001  (a preset this warm-up cannot shorten)
            print(f"warm_kernels: {name} skipped: {e}", file=sys.stderr)
            continue
        run_scenario(scen, keep=False)
        _warm_remote_tick(scen.config)
    _warm_relay(load_scenario("ideal", SHORT).config)
    # the adaptive method on the two-link arm (the presets that run it use other arms)
    run_scenario(load_scenario("ideal", {**SHORT, "local.methods": ["adaptive"]}), keep=False)
    # the live local side's one-tick path (local/online.py warm_up, which also steps each
    # group member's own packed call, as a twin following an operator runs): the observers'
    # group entry and adaptive's one-tick path on the two-link arm; the group of one (two-link
    # twin; MJCF twin); adaptive's compiled tick on an MJCF arm, and with identified friction
    # (MuJoCo's friction loop); the prelude alone (one method)
    from telerecon.local.online import warm_up

    cfg = load_scenario("ideal", {**SHORT, "local.methods": ["proposed", "no_torque", "hgp",
                                                             "twin", "adaptive"]}).config
    warm_up(cfg, exact=True)
    for name, sets in (("ideal", {"local.methods": ["twin"]}),
                       ("arm3_ideal", {"local.methods": ["proposed", "twin"]}),
                       # adaptive's compiled tick, standing for the twin beside it (issue
                       # 28's case), and the MJCF twin as a group of one
                       ("arm7_hard", {"local.methods": ["twin", "adaptive"]}),
                       ("arm7_hard", {"local.methods": ["twin"]}),
                       ("arm7_hard", {"local.methods": ["adaptive"],
                                      "local.adaptive_parameters": "friction"}),
                       ("ideal", {"local.methods": ["hold"]})):
        warm_up(load_scenario(name, {**SHORT, **sets}).config, exact=True)
    # the batch path of adaptive's friction on an MJCF arm, and the two-link regressor
    run_scenario(load_scenario("arm7_hard", {**SHORT, "local.methods": ["adaptive"],
                                             "local.adaptive_parameters": "friction"}),
                 keep=False)
    from telerecon.robot.regressor import momentum_regressor, regressor

    regressor(np.zeros(2), np.zeros(2), np.zeros(2))
    momentum_regressor(np.zeros(2), np.zeros(2))
    # the live local's compiled wait (local/tickloop.py), loaded as warm_up does it
    from telerecon.local.node import LocalNode

    node = LocalNode(cfg, ("127.0.0.1", 0), ("127.0.0.1", 9))
    if node._waiter is not None:
        node._waiter.warm()
    node.close()
    # and the ones that step the ticks themselves: the two-link arm's group of observers,
    # arm7's adaptive standing for the twin (issue 28's cases)
    for name, methods in (("ideal", ["proposed", "no_torque", "hgp", "twin"]),
                          ("arm7_hard", ["twin", "adaptive"])):
        fast = load_scenario(name, {**SHORT, "local.methods": methods}).config
        with tempfile.TemporaryDirectory() as tmp:
            node = LocalNode(fast, ("127.0.0.1", 0), ("127.0.0.1", 9),
                             estimates=str(Path(tmp) / "est"))
            if node._waiter is not None:
                node._waiter.warm()
            node.close()
    # and a saved recording (its forward kinematics)
    from telerecon.cli import main as cli

    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()), \
            contextlib.redirect_stderr(io.StringIO()):
        cli(["run", "ideal", "--set", "sim.T=0.3", "--set", "channel.delay=0.1", "--save",
             str(Path(tmp) / "warm.rrd")])
    print(f"warm_kernels: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
