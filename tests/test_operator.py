"""The keyboard operator, driven through real pseudo-terminals (``os.openpty``).

Bytes written into the master arrive at the slave as a terminal's keys would;
the operator reads the slave.  The last tests run a child process with the
slave as its stdin, as ``telerecon local --operator keyboard`` will be run.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import termios
import textwrap
import time

import numpy as np
import pytest

from telerecon.local.operator import KeyboardOperator, OperatorReference
from telerecon.remote.reference import PaperReference, SinesReference


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    yield master, slave
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def type_keys(master: int, op: KeyboardOperator, data: bytes, timeout: float = 5.0) -> bool:
    """Write ``data`` into the terminal; poll until the operator has read all of it.

    Returns whether any poll said something changed.
    """
    want = op.bytes_read + len(data)
    os.write(master, data)
    changed = False
    deadline = time.monotonic() + timeout
    while op.bytes_read < want:
        assert time.monotonic() < deadline, f"read {op.bytes_read} of {want} bytes"
        changed |= op.poll()
        time.sleep(0.001)
    return changed


UP, DOWN = b"\x1b[A", b"\x1b[B"


def test_keys_select_a_joint_and_nudge_its_target(pty_pair):
    master, slave = pty_pair
    with KeyboardOperator(3, step=0.05, fd=slave) as op:
        assert op.selected == 0 and op.offsets.tolist() == [0, 0, 0]
        assert not op.poll()  # nothing typed: nothing changed, and no blocking
        assert type_keys(master, op, b"2")
        assert op.selected == 1
        assert type_keys(master, op, UP + UP + b"+")
        np.testing.assert_array_equal(op.offsets, np.array([0, 3, 0]) * 0.05)
        assert type_keys(master, op, b"3" + DOWN + b"-_s")
        np.testing.assert_array_equal(op.offsets, np.array([0, 3, -4]) * 0.05)
        assert type_keys(master, op, b"1w=")
        np.testing.assert_array_equal(op.offsets, np.array([2, 3, -4]) * 0.05)
        assert op.selected == 0
        assert type_keys(master, op, b"r")
        np.testing.assert_array_equal(op.offsets, [0, 0, 0])
        assert type_keys(master, op, b"2w0")  # 0 resets too; the selection stays
        np.testing.assert_array_equal(op.offsets, [0, 0, 0])
        assert op.selected == 1
        assert op.keys_read == 16 and op.ignored == 0
        assert not op.quit_requested
        assert type_keys(master, op, b"q")
        assert op.quit_requested


def test_offsets_are_whole_steps_without_drift(pty_pair):
    """Ten ups and ten downs are exactly zero; summing 0.05 would leave 1.4e-17."""
    master, slave = pty_pair
    with KeyboardOperator(2, step=0.05, fd=slave) as op:
        type_keys(master, op, b"w" * 10)
        assert op.offsets[0] == 10 * 0.05 == 0.5
        type_keys(master, op, b"s" * 10)
        assert op.offsets.tolist() == [0.0, 0.0]


def test_a_joint_that_does_not_exist_and_unknown_bytes_are_ignored_and_counted(pty_pair):
    master, slave = pty_pair
    with KeyboardOperator(2, fd=slave) as op:
        # 3 and 9 (no such joint), x, a lone ESC then 'z', right arrow, ctrl-up (ESC [ 1 ; 5 A)
        changed = type_keys(master, op, b"39x\x1bz\x1b[C\x1b[1;5A")
        assert not changed
        assert op.ignored == 7 and op.keys_read == 0
        np.testing.assert_array_equal(op.offsets, [0, 0])
        assert op.selected == 0
        # and the keys after them still work
        assert type_keys(master, op, b"2\x1bOA")  # the up arrow in application cursor mode
        np.testing.assert_array_equal(op.offsets, [0, 0.05])


@pytest.mark.parametrize("cut", [1, 2])
def test_an_escape_sequence_split_over_two_reads_is_one_key(pty_pair, cut):
    master, slave = pty_pair
    with KeyboardOperator(2, step=0.1, fd=slave) as op:
        assert not type_keys(master, op, UP[:cut])  # only the start of it: nothing yet
        np.testing.assert_array_equal(op.offsets, [0, 0])
        assert op.keys_read == 0 and op.ignored == 0
        assert type_keys(master, op, UP[cut:])
        np.testing.assert_array_equal(op.offsets, [0.1, 0])
        assert op.keys_read == 1 and op.ignored == 0


def test_feed_splits_anywhere_the_same_as_whole():
    """Every way to cut a key stream into two reads gives the same state (no terminal)."""
    stream = b"2" + UP + b"x" + DOWN + DOWN + b"\x1b[1;2B1" + UP + b"\x1bOB" + b"q"
    master, slave = os.openpty()
    try:
        whole = KeyboardOperator(2, fd=slave)
        whole.feed(stream)
        for k in range(len(stream) + 1):
            op = KeyboardOperator(2, fd=slave)
            op.feed(stream[:k])
            op.feed(stream[k:])
            assert (op.offsets.tolist(), op.selected, op.keys_read, op.ignored,
                    op.quit_requested) == (whole.offsets.tolist(), whole.selected,
                                           whole.keys_read, whole.ignored, True), k
            op.close()
        whole.close()
    finally:
        os.close(master)
        os.close(slave)
    assert whole.offsets.tolist() == [0.0, -0.05] and whole.ignored == 2


def test_cbreak_while_open_and_the_terminal_restored_on_close(pty_pair):
    master, slave = pty_pair
    before = termios.tcgetattr(slave)
    assert before[3] & termios.ICANON and before[3] & termios.ECHO
    op = KeyboardOperator(2, fd=slave)
    during = termios.tcgetattr(slave)
    assert not during[3] & termios.ICANON and not during[3] & termios.ECHO
    assert during[3] & termios.ISIG  # Ctrl-C still interrupts
    op.close()
    assert termios.tcgetattr(slave) == before
    op.close()  # twice is fine
    assert termios.tcgetattr(slave) == before
    with pytest.raises(ValueError, match="closed"):
        op.poll()


def test_the_terminal_is_restored_when_the_block_raises(pty_pair):
    master, slave = pty_pair
    before = termios.tcgetattr(slave)
    with pytest.raises(RuntimeError, match="boom"), KeyboardOperator(2, fd=slave):
        assert termios.tcgetattr(slave) != before
        raise RuntimeError("boom")
    assert termios.tcgetattr(slave) == before


def test_an_operator_dropped_without_close_restores_the_terminal(pty_pair):
    master, slave = pty_pair
    before = termios.tcgetattr(slave)
    op = KeyboardOperator(2, fd=slave)
    assert termios.tcgetattr(slave) != before
    del op
    assert termios.tcgetattr(slave) == before


def test_a_terminal_that_hangs_up_ends_the_input_not_the_operator():
    master, slave = os.openpty()
    op = KeyboardOperator(2, fd=slave)
    os.write(master, b"w")
    deadline = time.monotonic() + 5
    while op.keys_read < 1:
        assert time.monotonic() < deadline
        op.poll()
    os.close(master)
    op.poll()  # EIO or end of file: no exception
    assert op.input_closed and not op.quit_requested
    np.testing.assert_array_equal(op.offsets, [0.05, 0])
    op.close()
    os.close(slave)


def test_a_fd_that_is_not_a_terminal_is_a_clear_value_error(tmp_path):
    r, w = os.pipe()
    try:
        with pytest.raises(ValueError, match="^--operator keyboard needs a terminal; "
                                             f"file descriptor {r} is not one$"):
            KeyboardOperator(2, fd=r)
    finally:
        os.close(r)
        os.close(w)
    with open(tmp_path / "f", "w") as f, pytest.raises(ValueError, match="needs a terminal"):
        KeyboardOperator(2, fd=f.fileno())


def test_stdin_that_is_not_a_terminal_says_stdin(monkeypatch):
    with open(os.devnull) as null:  # what a process started with stdin=DEVNULL has
        monkeypatch.setattr(sys, "stdin", null)
        with pytest.raises(ValueError) as e:
            KeyboardOperator(2)
    assert str(e.value) == "--operator keyboard needs a terminal; stdin is not one"


def test_bad_joint_count_or_step_is_a_value_error(pty_pair):
    _, slave = pty_pair
    before = termios.tcgetattr(slave)
    for kwargs in ({"n_joints": 0}, {"n_joints": 2, "step": 0.0},
                   {"n_joints": 2, "step": float("nan")}):
        with pytest.raises(ValueError):
            KeyboardOperator(fd=slave, **kwargs)
    assert termios.tcgetattr(slave) == before  # refused before touching the terminal


def test_help_text_names_the_keys_and_the_joints(pty_pair):
    _, slave = pty_pair
    with KeyboardOperator(7, step=0.02, fd=slave) as op:
        text = op.help_text()
        assert len(text.splitlines()) == 2
        for needle in ("1-7", "up/down", "+/-", "w/s", "0.02 rad", "r", "q quits"):
            assert needle in text, needle
        assert op.status_text() == ("joint 1 selected; offsets [+0.000, +0.000, +0.000, +0.000, "
                                    "+0.000, +0.000, +0.000] rad")
    with KeyboardOperator(1, fd=slave) as op:
        assert "1 select" in op.help_text()


# ----------------------------------------------------------------- the reference it moves


def test_operator_reference_adds_the_offsets_of_the_moment(pty_pair):
    master, slave = pty_pair
    base = PaperReference()
    t = np.linspace(0, 100, 501)
    q0, qd0 = base(t)
    with KeyboardOperator(2, step=0.05, fd=slave) as op:
        ref = OperatorReference(base, op)
        q, qd = ref(t)
        assert np.array_equal(q, q0) and np.array_equal(qd, qd0)
        type_keys(master, op, b"2" + UP + UP + b"1-")
        q, qd = ref(t)
        np.testing.assert_array_equal(q, q0 + [-0.05, 0.1])
        assert np.array_equal(qd, qd0)  # a step in q_r, no impulse in qd_r
        # single ticks see the same numbers as the whole array
        q1, _ = ref(t[7:8])
        assert q1.tobytes() == q[7:8].tobytes()


def test_operator_reference_refuses_offsets_of_the_wrong_size(pty_pair):
    _, slave = pty_pair
    sines = SinesReference((0.0,) * 3, (0.1,) * 3, (1.0,) * 3, (0.0,) * 3)
    with KeyboardOperator(2, fd=slave) as op, pytest.raises(ValueError, match="3 joints"):
        OperatorReference(sines, op)


# ----------------------------------------------------------------- a real child process


CHILD = textwrap.dedent("""
    import json, sys, termios, time
    from telerecon.local.operator import KeyboardOperator

    before = termios.tcgetattr(0)
    ticks = 0
    try:
        with KeyboardOperator(3, step=0.05) as op:
            print(op.help_text(), file=sys.stderr, flush=True)
            print("ready", flush=True)
            while not op.quit_requested:
                op.poll()
                ticks += 1
                time.sleep(0.001)
            how = "quit"
    except KeyboardInterrupt:
        how = "interrupted"
    print(json.dumps({"how": how, "offsets": op.offsets.tolist(), "selected": op.selected,
                      "keys": op.keys_read, "ignored": op.ignored, "ticks": ticks,
                      "restored": termios.tcgetattr(0) == before}), flush=True)
""")


def run_child(keys: list[bytes], controlling: bool = False) -> tuple[dict, str, int]:
    """The child on a fresh pty as stdin; type ``keys`` (with pauses) once it is ready."""
    master, slave = os.openpty()
    code = CHILD
    if controlling:  # make the pty the child's controlling terminal, as a login shell does
        code = ("import fcntl, termios\nfcntl.ioctl(0, termios.TIOCSCTTY, 0)\n" + CHILD)
    p = subprocess.Popen([sys.executable, "-c", code], stdin=slave, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, start_new_session=True)
    os.close(slave)
    try:
        ready, _, _ = select.select([p.stdout], [], [], 60)
        assert ready, "the child never got ready"
        assert p.stdout.readline() == b"ready\n"
        for k in keys:
            os.write(master, k)
            time.sleep(0.05)  # the child polls between the writes: split reads happen
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        os.close(master)
    return json.loads(out), err.decode(), p.returncode


@pytest.mark.process
def test_a_child_process_reads_its_stdin_terminal_until_q():
    res, err, code = run_child([b"2", b"+", b"\x1b", b"[A", UP, b"3", DOWN + b"x", b"q"])
    assert code == 0, err
    assert res["how"] == "quit"
    assert res["offsets"] == [0.0, 3 * 0.05, -0.05]
    assert res["selected"] == 2 and res["keys"] == 7 and res["ignored"] == 1
    assert res["restored"]
    assert res["ticks"] > 8  # it polled in a loop, not once at the end
    assert "operator keys: 1-3 select a joint" in err


@pytest.mark.process
def test_ctrl_c_in_the_terminal_interrupts_the_child_and_restores_the_terminal():
    res, err, code = run_child([b"w", b"\x03"], controlling=True)
    assert code == 0, err
    assert res["how"] == "interrupted"
    assert res["offsets"] == [0.05, 0.0, 0.0]
    assert res["restored"]
