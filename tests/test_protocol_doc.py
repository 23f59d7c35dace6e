"""docs/PROTOCOL.md against channel/wire.py, so the document cannot drift from the code;
and the document's reference driver (scenarios/driver_example.py) against a real local."""

from __future__ import annotations

import ast
import json
import math
import re
import signal
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from telerecon.channel import realtime as rt
from telerecon.channel import wire

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "PROTOCOL.md").read_text()
DRIVER = ROOT / "scenarios" / "driver_example.py"
TYPES = {"char[4]": "4s", "uint8": "B", "uint16": "H", "uint32": "I", "uint64": "Q",
         "float64": "d"}


def table(name: str) -> list[list[str]]:
    """The body rows of the table between ``<!-- name -->`` and ``<!-- /name -->``."""
    m = re.search(rf"<!-- {name} -->\n(.*?)<!-- /{name} -->", DOC, re.S)
    assert m, f"no {name} in docs/PROTOCOL.md"
    rows = [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in m.group(1).strip().splitlines()]
    return rows[2:]  # past the head and the |---| line


def code(text: str) -> str:
    return text.strip().strip("`")


def test_the_header_table_is_wire_header():
    rows = table("header-table")
    assert [r[3] for r in rows] == ["magic", "version", "kind", "joints", "session", "seq",
                                    "t_send"]
    fmt = "<" + "".join(TYPES[r[2]] for r in rows)
    assert fmt == wire.HEADER.format
    off = 0
    for r in rows:
        assert int(r[0]) == off, r
        assert int(r[1]) == struct.calcsize("<" + TYPES[r[2]]), r
        off += int(r[1])
    assert off == wire.HEADER_SIZE == 28
    assert "`TRCN`" in rows[0][4] and wire.MAGIC == b"TRCN"
    assert rows[1][4] == str(wire.VERSION)


def test_the_kinds_table_is_wire_sizes():
    rows = {r[0]: r for r in table("kinds-table")}
    assert {k: int(r[1]) for k, r in rows.items()} == {
        "STATE": wire.STATE, "COMMAND": wire.COMMAND, "TICK": wire.TICK}
    for name, r in rows.items():
        kind = getattr(wire, name)
        formula = code(r[4])
        for n in range(0, 9) if kind != wire.TICK else (0,):
            assert eval(formula, {}, {"n": n}) == wire.size(kind, n), (name, n)
        # the payload names, in order: scalars then per-joint arrays
        names = re.findall(r"`([a-z_0-9]+)(\[n\])?`", r[3])
        assert sum(1 for _, a in names if not a) == wire._SCALARS[kind]
        assert sum(1 for _, a in names if a) == wire._ARRAYS[kind]


def test_every_drop_reason_is_documented_in_the_order_decode_checks_them():
    rows = table("reasons-table")
    documented = [code(r[0]) for r in rows]
    assert sorted(documented) == sorted(wire.REASONS)
    n = 2
    good = wire.state(1, 2, 3.0, 3.0, 0.0, 0.0, -1, [0.1, 0.2], [0.0, 0.0], [0.0, 0.0],
                      [0.0, 0.0])
    assert isinstance(wire.decode(good, n, (wire.STATE,)), wire.Packet)

    def header(**kw):
        f = dict(zip(("magic", "version", "kind", "joints", "session", "seq", "t_send"),
                     wire.HEADER.unpack_from(good), strict=True))
        f.update(kw)
        return wire.HEADER.pack(*f.values())

    body = good[wire.HEADER_SIZE:]
    nan_body = body[:8] + struct.pack("<d", math.nan) + body[16:]
    # one datagram per reason that fails that check and every check after it: decode
    # must name the first, as the document's order says
    bad = {
        "short": good[:27],
        "magic": header(magic=b"XXXX", version=9, kind=9, joints=5) + body[:8],
        "version": header(version=9, kind=9, joints=5) + body[:8],
        "kind": header(kind=9, joints=5) + body[:8],
        "unexpected": header(kind=wire.COMMAND, joints=5) + body[:8],
        "joints": header(joints=5) + nan_body[:8],
        "length": good + b"\0" * 8,
        "nonfinite": good[:wire.HEADER_SIZE] + nan_body,
    }
    for reason in documented:
        assert wire.decode(bad[reason], n, (wire.STATE,)) == reason, reason
    assert [documented.index(r) for r in ("short", "magic", "version", "kind")] == [0, 1, 2, 3]
    assert documented.index("unexpected") < documented.index("joints") < \
        documented.index("length") < documented.index("nonfinite")


def _example_bytes() -> bytes:
    m = re.search(r"```hex\n(.*?)```", DOC, re.S)
    return bytes.fromhex(m.group(1).replace("\n", " "))


def test_the_worked_example_decodes_to_the_documented_values():
    data = _example_bytes()
    rows = table("example-table")
    # the table's bytes, field by field, are the hex dump, at the offsets it says
    off = 0
    for r in rows:
        assert int(r[0]) == off, r
        chunk = bytes.fromhex(code(r[1]))
        assert data[off:off + len(chunk)] == chunk, r
        assert len(chunk) == struct.calcsize("<" + TYPES[r[3]]), r
        off += len(chunk)
    assert off == len(data) == wire.size(wire.STATE, 2) == 124
    values = {r[2]: ast.literal_eval(code(r[4])) for r in rows}
    p = wire.decode(data, 2, (wire.STATE,))
    assert isinstance(p, wire.Packet), p
    assert wire.MAGIC == values["magic"] and wire.VERSION == values["version"]
    assert (p.kind, p.n, p.session, p.seq, p.t_send) == (
        values["kind"], values["joints"], values["session"], values["seq"], values["t_send"])
    assert (p.t_sample, p.echo_t1, p.echo_t2, p.cmd_seq) == (
        values["t_sample"], values["echo_t1"], values["echo_t2"], values["cmd_seq"])
    for name, arr in zip(("q", "qd", "eta_hat", "tau_hat"), p.arrays(), strict=True):
        assert arr.tolist() == [values[f"{name}[0]"], values[f"{name}[1]"]], name
    # the document's own Python call gives these bytes
    call = re.search(r"```python\n(from telerecon.channel import wire\nwire\.state.*?)```",
                     DOC, re.S).group(1)
    ns: dict = {}
    exec(call.replace("wire.state(", "out = wire.state(", 1), ns)
    assert ns["out"] == data


def test_the_documents_struct_only_decoder_reads_the_example():
    snippet = re.search(r"```python\n(import struct\nmagic.*?)```", DOC, re.S).group(1)
    ns = {"data": _example_bytes()}
    exec(snippet, ns)
    assert (ns["magic"], ns["version"], ns["kind"], ns["joints"]) == (b"TRCN", 1, 1, 2)
    assert ns["q"] == (0.5, -0.25) and ns["tau_hat"] == (0.2, -0.1)
    assert ns["cmd_seq"] == 999.0 and ns["t_sample"] == 2451.25


# ---------------------------------------------------------------------- the driver


def test_the_driver_imports_nothing_of_telerecon_or_numpy():
    src = DRIVER.read_text()
    mods = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            mods.add((node.module or "").split(".")[0])
    assert {"struct", "socket"} <= mods
    assert not mods & {"telerecon", "numpy", "scipy", "mujoco"}, mods


def _run_driver_against_local(tmp_path, driver_args: list[str], local_args: list[str]):
    local_port, driver_port = rt.free_udp_ports("127.0.0.1", 2)
    est = tmp_path / "est.f64"
    local = subprocess.Popen(
        [sys.executable, "-m", "telerecon", "local", "ideal", "--listen",
         f"127.0.0.1:{local_port}", "--peer", f"127.0.0.1:{driver_port}", "--duration", "3",
         "--json", "--estimates", str(est), "--set", 'local.methods=["hold","proposed"]',
         *local_args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    driver = subprocess.Popen(
        [sys.executable, str(DRIVER), "--listen", f"127.0.0.1:{driver_port}", "--peer",
         f"127.0.0.1:{local_port}", "--duration", "60", *driver_args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = local.communicate(timeout=120)
        assert local.returncode == 0, err[-2000:]
        driver.send_signal(signal.SIGINT)
        d_out, d_err = driver.communicate(timeout=20)
        assert driver.returncode == 0, d_err[-2000:]
    finally:
        for p in (local, driver):
            if p.poll() is None:
                p.kill()
                p.wait()
    stats = json.loads(out.strip().splitlines()[-1])
    dstats = json.loads(d_out.strip().splitlines()[-1])
    meta = json.loads((tmp_path / "est.f64.json").read_text())
    from telerecon.local.node import estimate_width

    rows = rt.read_rows(str(est), estimate_width(2, meta["methods"]))
    return stats, dstats, rows


def _check_used(stats: dict, dstats: dict, rows: np.ndarray) -> None:
    rx = stats["receive"]
    assert stats["malformed_dropped"] == 0 and rx["malformed"] == {}
    assert stats["packets_received"] > 1000  # ~ 1 kHz for most of 3 s
    assert rx["delivered"] == stats["packets_received"]  # no copies on loopback
    # the driver heard the local side's commands and echoed them
    assert dstats["commands_received"] > 1000 and dstats["malformed"] == 0
    assert dstats["state_sent"] >= rx["delivered"]
    # used: once the first sample came, every tick had one within max_age (5 s), and a
    # fresh one: 0-1 steps old (a stall of this shared machine, up to ~0.2 s seen, ages a
    # few ticks' samples: hence quantiles, not the maximum)
    valid = rows[:, 2].astype(bool)
    first = int(np.argmax(valid))
    assert valid.any() and valid[first:].all()
    age = rows[first:, 3]
    assert np.median(age) <= 1 and np.quantile(age, 0.9) <= 10
    # the loop closed: the local commanded, the driver's robot followed, the local saw
    # it follow (hold = the received q); the fake robot settles in ~1 s under its PD law
    q_ref, hold = rows[:, 4:6], rows[:, 6:8]
    late = rows[:, 1] - rows[0, 1] > 1.5
    assert (late & valid).sum() > 500
    assert np.abs(hold[late & valid] - q_ref[late & valid]).max() < 0.05


@pytest.fixture(scope="module")
def driver_run(tmp_path_factory):
    """One run of the driver against a real local, its clock 5 s ahead (a second host) and
    the local side on ``--clock sync``: it feeds the local (the first test) and its echoes
    give the offset (the second).  The clock exchange only reads the stamps the driver
    sends anyway, so a driver on the local's own clock is the same run with no offset."""
    return _run_driver_against_local(tmp_path_factory.mktemp("driver"),
                                     ["--clock-offset", "5.0"], ["--clock", "sync"])


@pytest.mark.process
@pytest.mark.realtime
def test_the_reference_driver_feeds_a_real_local(driver_run):
    _check_used(*driver_run)


@pytest.mark.process
@pytest.mark.realtime
def test_the_reference_driver_clock_exchange_gives_its_offset(driver_run):
    """The driver's clock 5 s ahead (a second host): --clock sync finds it from the echoes."""
    stats = driver_run[0]
    assert stats["clock"]["exchanges"] > 1000
    assert stats["clock"]["offset_s"] == pytest.approx(5.0, abs=1e-3)
