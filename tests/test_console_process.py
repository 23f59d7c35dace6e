"""The operator's console in a real ``telerecon live --lockstep``: the local process's
status lines and events on live's stderr (plain lines: stderr is a pipe here), none with
--quiet; stdout's JSON as before, with what each side's logging thread dropped."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.process

RUN = [sys.executable, "-m", "telerecon", "live", "ideal", "--lockstep", "--json",
       "--set", "sim.T=1", "--set", "channel.delay=0.2", "--set", "sim.gravity=0",
       "--set", 'local.methods=["proposed","hold"]']


def test_live_prints_the_local_status_line_on_stderr_and_quiet_prints_none(tmp_path):
    r = subprocess.run([*RUN, "--save", str(tmp_path / "live.rrd")], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    status = [x for x in lines if x.startswith("local t=") and "pkt/s" in x]
    assert status and "\r" not in r.stderr, r.stderr  # a pipe: plain lines, none in place
    assert all("lockstep clock" in x and "misses 0" in x for x in status), status
    assert status[-1].startswith("local t=1.0s  link up, age 200 ms"), status
    assert any(x.startswith("local t=0.2s  first sample received, 200 ms old")
               for x in lines), lines
    out = json.loads(r.stdout)
    for side in ("remote", "local"):
        logged = out["metrics"]["realtime"][side]["logging"]
        assert logged["samples"] == 100 and logged["samples_dropped"] == 0, logged
    q = subprocess.run([*RUN, "--quiet"], capture_output=True, text=True, timeout=300)
    assert q.returncode == 0, q.stderr
    assert not [x for x in q.stderr.splitlines() if x.startswith("local t=")], q.stderr
    quiet = json.loads(q.stdout)["metrics"]
    assert "logging" not in quiet["realtime"]["local"]  # headless: nothing logged
    assert quiet["proposed"] == out["metrics"]["proposed"]  # the console changes no number
