"""docs/API.md's "Online: your own loop" example, run as printed against a real remote."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import telerecon as tr
from telerecon.channel import realtime as rt
from telerecon.remote.live import truth_width

ROOT = Path(__file__).resolve().parents[1]
API = (ROOT / "docs" / "API.md").read_text()
PORTS_LINE = 'ME, REMOTE = ("127.0.0.1", 9002), ("127.0.0.1", 9001)'


def example() -> str:
    m = re.search(r"<!-- online-example[^>]*-->\n```python\n(.*?)```", API, re.S)
    assert m, "no online example in docs/API.md"
    return m.group(1)


@pytest.mark.process
def test_online_local_is_public_and_lazy():
    from telerecon.local import OnlineLocal, ReceiveStats
    from telerecon.local.online import OnlineLocal as Defined

    assert tr.OnlineLocal is OnlineLocal is Defined
    assert "OnlineLocal" in tr.__all__ and "OnlineLocal" in dir(tr)
    assert ReceiveStats().dropped == 0
    # importing the package stays light (the name loads on first use)
    code = ("import sys, telerecon; "
            "print(sorted(m for m in ('numba', 'mujoco', 'telerecon.local.online') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.process
@pytest.mark.realtime
def test_the_documented_loop_tracks_a_real_remote(tmp_path, capsys):
    code = example()
    assert code.count(PORTS_LINE) == 1 and "SECONDS = 3.0" in code
    remote_port, me_port = rt.free_udp_ports("127.0.0.1", 2)
    code = code.replace(PORTS_LINE, f'ME, REMOTE = ("127.0.0.1", {me_port}), '
                                    f'("127.0.0.1", {remote_port})')
    truth = tmp_path / "truth.f64"
    remote = subprocess.Popen(
        [sys.executable, "-m", "telerecon", "remote", "ideal", "--set", "sim.gravity=0",
         "--listen", f"127.0.0.1:{remote_port}", "--peer", f"127.0.0.1:{me_port}",
         "--duration", "60", "--truth", str(truth), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ns: dict = {}
        exec(compile(code, "docs/API.md:online-example", "exec"), ns)
        remote.send_signal(signal.SIGTERM)  # it ends its loop cleanly and flushes the truth
        out, err = remote.communicate(timeout=30)
        assert remote.returncode == 0, err[-2000:]
    finally:
        if remote.poll() is None:
            remote.kill()
            remote.wait()
    printed = capsys.readouterr().out
    assert "'malformed_dropped': 0" in printed and "link down: False" in printed
    live, track = ns["live"], np.array(ns["track"])
    assert live.tick == 3000 and live.stats.dropped == 0
    assert live.stats.delivered > 1000  # the remote sends 1 kHz; it starts within ~1 s
    assert len(track) > 1000 and np.isfinite(track).all()
    # the remote's true q at each estimate's instant (both stamp with time.monotonic)
    rows = rt.read_rows(str(truth), truth_width(2))
    k = np.rint((track[:, 0] - rows[0, 1]) / 1e-3).astype(np.int64)
    ok = (k >= 0) & (k < len(rows))
    assert ok.mean() > 0.99
    t, q = track[ok, 0], rows[k[ok], 2:4]
    settled = t - t[0] > 0.5  # the observers start at q0, not where the remote is
    assert settled.sum() > 500
    err_prop = np.abs(track[ok, 1:3] - q)[settled].max()
    err_extr = np.abs(track[ok, 3:5] - q)[settled].max()
    # the samples are ~1 ms old and the motion smooth: extrapolating them is nearly exact
    # (measured ~1e-6 rad); the proposed observer's own dynamics leave a few mrad (~4e-3)
    assert err_extr < 1e-3, err_extr
    assert err_prop < 2e-2, err_prop
    # which is tracking: an estimate frozen at its first value would be off by ~0.18 rad
    frozen = np.abs(track[ok, 3:5][0] - q)[settled].max()
    assert frozen > 0.1, frozen
