"""The live files' row schemas: what the writers put in a row is what the scoring reads.

In process and fast: the row builders of the remote's truth and the local's
estimates write through a real RowFile, and the scoring's column layouts
(:func:`telerecon.livescore.layouts`, :func:`telerecon.livescore.aligned`)
read every column back by name, for a 2-joint and a 7-joint arm.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from telerecon import livescore
from telerecon.channel import realtime as rt
from telerecon.channel.relay import PACKET_LOG
from telerecon.local.node import estimate_columns, estimate_row, estimate_schema, estimate_width
from telerecon.remote.live import TRUTH, TRUTH_COLUMNS, truth_row, truth_width

METHODS = ["proposed", "no_torque", "twin"]
TRUTH_BLOCKS = ("q", "qd", "tau", "tau_hat", "q_ref", "eta_hat")
DT = 1e-3


def _cfg(n: int):
    """What the layouts and the alignment read of a Config: the arm's n and sim.dt."""
    return SimpleNamespace(sim=SimpleNamespace(q0=[0.0] * n, dt=DT))


def _check_contiguous(schema: rt.RowSchema, n: int) -> None:
    lay = schema.layout(n)
    assert list(lay) == list(schema.names)  # one place per column, in the declared order
    assert len(set(schema.names)) == len(schema.columns)
    at = 0
    for col, name in zip(schema.columns, schema.names, strict=True):
        where = lay[name]
        if col.endswith("[n]"):
            assert where == slice(at, at + n)
            at += n
        else:
            assert where == at
            at += 1
    assert at == schema.width(n)


@pytest.mark.parametrize("n", [2, 7])
def test_every_schema_has_unique_names_and_contiguous_columns(n):
    for schema in (TRUTH, estimate_schema(METHODS), estimate_schema(["proposed"]), PACKET_LOG,
                   rt.RX_LOG):
        _check_contiguous(schema, n)
    assert truth_width(n) == 2 + 6 * n
    assert estimate_width(n, METHODS) == 4 + n + 2 * n * len(METHODS)
    assert PACKET_LOG.width(n) == 4 and rt.RX_LOG.width(n) == 3
    assert estimate_schema(METHODS).columns == estimate_columns(METHODS)
    assert TRUTH.columns == TRUTH_COLUMNS


def test_a_repeated_column_name_is_refused():
    with pytest.raises(ValueError, match="repeated"):
        rt.RowSchema(("tick", "q[n]", "q"))
    with pytest.raises(ValueError, match="repeated"):
        estimate_schema(["twin", "twin"])


def _write(path, width, rows) -> np.ndarray:
    f = rt.RowFile(str(path), width, block=3)  # a few blocks: the flushes are exercised too
    for r in rows:
        f.add(r)
    f.close()
    return np.asarray(rt.read_rows(str(path), width))


@pytest.mark.parametrize("n", [2, 7])
def test_the_writers_rows_read_back_by_name(n, tmp_path):
    rng = np.random.default_rng(n)
    m = 8
    # the remote's chunk and the local's, every cell a different number
    c = SimpleNamespace(**{b: rng.standard_normal((m, n)) for b in TRUTH_BLOCKS})
    stamps = 100.0 + np.arange(m) * DT
    truth = _write(tmp_path / "truth.f64", truth_width(n),
                   [truth_row(10 + j, stamps[j], c, j) for j in range(m)])
    chunk = SimpleNamespace(valid=rng.random(m) > 0.5, age=rng.integers(0, 90, m),
                            x1={k: rng.standard_normal((m, n)) for k in METHODS},
                            x2={k: rng.standard_normal((m, n)) for k in METHODS})
    q_ref = rng.standard_normal(n)
    est = _write(tmp_path / "est.f64", estimate_width(n, METHODS),
                 [estimate_row(10 + j, stamps[j], q_ref, chunk, j, METHODS) for j in range(m)])
    # the live node writes a catch-up chunk's rows as one block: the same rows
    from telerecon.local.node import LocalNode

    block = rt.RowFile(str(tmp_path / "block.f64"), estimate_width(n, METHODS), block=3)
    node = SimpleNamespace(n=n, dt=DT, lockstep=False, _q_ref=q_ref,
                           online=SimpleNamespace(methods=METHODS), estimates=block)
    LocalNode._add_rows(node, 10, stamps, chunk)
    block.close()
    np.testing.assert_array_equal(rt.read_rows(block.path, block.width), est)

    tc, ec = livescore.layouts(_cfg(n), METHODS)
    np.testing.assert_array_equal(truth[:, tc["tick"]], 10 + np.arange(m))
    np.testing.assert_array_equal(truth[:, tc["t_sample"]], stamps)
    for b in TRUTH_BLOCKS:
        np.testing.assert_array_equal(truth[:, tc[b]], getattr(c, b))
    np.testing.assert_array_equal(est[:, ec["tick"]], 10 + np.arange(m))
    np.testing.assert_array_equal(est[:, ec["t"]], stamps)
    np.testing.assert_array_equal(est[:, ec["valid"]], chunk.valid)
    np.testing.assert_array_equal(est[:, ec["age"]], chunk.age)
    np.testing.assert_array_equal(est[:, ec["q_ref"]], np.tile(q_ref, (m, 1)))
    for k in METHODS:
        np.testing.assert_array_equal(est[:, ec[f"x1/{k}"]], chunk.x1[k])
        np.testing.assert_array_equal(est[:, ec[f"x2/{k}"]], chunk.x2[k])


@pytest.mark.parametrize("n", [2, 7])
def test_the_scorings_alignment_matches_ticks_by_time_stamp(n, tmp_path):
    """``aligned`` pairs each estimate with the truth of the same instant (the remote's
    stamps 5 s ahead on its clock: its offset in the meta file takes them back)."""
    rng = np.random.default_rng(7 + n)
    m, offset = 12, 5.0
    c = SimpleNamespace(**{b: rng.standard_normal((m, n)) for b in TRUTH_BLOCKS})
    stamps = 50.0 + np.arange(m) * DT
    _write(tmp_path / "truth.f64", truth_width(n),
           [truth_row(j, stamps[j] + offset, c, j) for j in range(m)])
    (tmp_path / "truth.f64.json").write_text(json.dumps(
        {"offset": offset, "columns": TRUTH_COLUMNS}))
    # the local's estimates of ticks 3 ... 16: the last four come after the truth ends
    ticks = np.arange(3, 3 + m + 2)
    x = SimpleNamespace(valid=np.ones(len(ticks), bool), age=np.zeros(len(ticks)),
                        x1={k: rng.standard_normal((len(ticks), n)) for k in METHODS},
                        x2={k: rng.standard_normal((len(ticks), n)) for k in METHODS})
    _write(tmp_path / "estimates.f64", estimate_width(n, METHODS),
           [estimate_row(int(i), 50.0 + i * DT, np.zeros(n), x, j, METHODS)
            for j, i in enumerate(ticks)])
    (tmp_path / "estimates.f64.json").write_text(json.dumps(
        {"methods": METHODS, "columns": estimate_columns(METHODS)}))

    assert livescore.estimate_methods(tmp_path) == METHODS
    tc, ec = livescore.layouts(_cfg(n), METHODS)
    pairs = list(livescore.aligned(_cfg(n), tmp_path, chunk=4))
    tr = np.concatenate([p[0] for p in pairs])
    est = np.concatenate([p[1] for p in pairs])
    np.testing.assert_array_equal(tr[:, tc["tick"]], np.arange(3, m))
    np.testing.assert_array_equal(est[:, ec["tick"]], np.arange(3, m))
    np.testing.assert_array_equal(tr[:, tc["q"]], c.q[3:])
    np.testing.assert_array_equal(est[:, ec["x2/twin"]], x.x2["twin"][: m - 3])


def test_a_row_file_written_by_its_thread_holds_every_block_in_order(tmp_path):
    """RowFile's full blocks are written by a thread of its own, from a spare buffer: the
    file holds every row in order, however the blocks and the flushes fall (a block
    refilled while the last one is written, flushes of part of a block, add_rows across
    blocks), and the rows are all there once it is closed."""
    rng = np.random.default_rng(3)
    rows = rng.standard_normal((5000, 6))
    path = tmp_path / "rows.f64"
    f = rt.RowFile(str(path), 6, block=64)
    at = 0
    while at < len(rows):
        k = int(rng.integers(1, 300))
        if k % 3 == 0:
            for r in rows[at:at + k]:
                f.add(tuple(r) if k % 2 else r)
        else:
            f.add_rows(rows[at:at + k])
        at += k
        if k % 7 == 0:
            f.flush()
    f.close()
    assert f.rows == len(rows) and not f._writer.thread.is_alive()
    assert np.array_equal(np.asarray(rt.read_rows(str(path), 6)), rows)


def test_a_row_file_whose_write_fails_says_so_at_the_next_flush(tmp_path):
    """A write that fails on the writing thread (here: the file is not writable) is raised
    in the owner's thread, at its next flush or at close and at every one after, not lost
    with the thread."""
    path = tmp_path / "rows.f64"
    f = rt.RowFile(str(path), 2, block=4)
    f._writer.f = open(path, "rb")  # noqa: SIM115 - a file the thread cannot write
    try:
        f.add_rows(np.ones((4, 2)))  # a full block: handed to the thread, which fails
        with pytest.raises(OSError):
            f.add_rows(np.ones((4, 2)))
            f.flush()
            f.close()
        with pytest.raises(OSError):  # and again: nothing handed to a thread that has ended
            f.add_rows(np.ones((4, 2)))
    finally:
        f._writer.f.close()
        f.f.close()
    assert not f._writer.thread.is_alive()
