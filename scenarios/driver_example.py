"""A reference driver written from docs/PROTOCOL.md alone: a made-up 2-joint robot as the remote.

It uses only the standard library (``struct`` and ``socket`` for the wire; no
telerecon, no numpy), as a driver for a real robot would.  It takes the
remote's place: every tick it reads the COMMAND packets that arrived, keeps
the newest by send time, moves its fake robot (each joint a unit inertia
under the PD law tau = kp (q_r - q) + kd (qd_r - qd)), and sends one STATE
packet with the clock-exchange echoes filled in.  Run a local side against it::

    telerecon local ideal --listen 127.0.0.1:9002 --peer 127.0.0.1:9001 \\
        --set 'local.methods=["hold","extrapolate"]' --duration 10 --json
    python scenarios/driver_example.py --listen 127.0.0.1:9001 --peer 127.0.0.1:9002

Ctrl-C (or ``--duration``) ends it; it prints its statistics as one JSON line.
``--clock-offset S`` adds S seconds to every stamp it writes, as a second
host's clock would; ``telerecon local --clock sync`` then finds S from the echoes.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import signal
import socket
import struct
import time

HEADER = struct.Struct("<4sBBHIQd")  # magic, version, kind, joints, session, seq, t_send
MAGIC, VERSION, STATE, COMMAND = b"TRCN", 1, 1, 2
N = 2  # joints
KP, KD = 30.0, 10.0  # the fake robot's PD law (per unit inertia)


def state_packet(session: int, seq: int, t_send: float, t_sample: float, echo_t1: float,
                 echo_t2: float, cmd_seq: int, q, qd, eta_hat, tau_hat) -> bytes:
    """STATE: header, then t_sample, echo_t1, echo_t2, cmd_seq, q[n], qd[n], eta_hat[n],
    tau_hat[n], all float64 little-endian (PROTOCOL.md, "Kinds and payloads")."""
    head = HEADER.pack(MAGIC, VERSION, STATE, N, session, seq, t_send)
    body = struct.pack(f"<{4 + 4 * N}d", t_sample, echo_t1, echo_t2, float(cmd_seq),
                       *q, *qd, *eta_hat, *tau_hat)
    return head + body


def read_command(data: bytes):
    """(seq, t_send, q_r, qd_r) of a COMMAND datagram, or None if it is to be dropped
    (the checks of PROTOCOL.md, "What every receiver drops and counts")."""
    if len(data) < HEADER.size:
        return None
    magic, version, kind, joints, _session, seq, t_send = HEADER.unpack_from(data)
    if magic != MAGIC or version != VERSION or kind != COMMAND or joints != N:
        return None
    if len(data) != HEADER.size + 8 * (1 + 2 * N):
        return None
    values = struct.unpack_from(f"<{1 + 2 * N}d", data, HEADER.size)
    if not all(math.isfinite(v) for v in (t_send, *values)):
        return None
    return seq, t_send, list(values[1:1 + N]), list(values[1 + N:])


def address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", required=True, help="HOST:PORT where commands arrive")
    ap.add_argument("--peer", required=True, help="HOST:PORT of the local side")
    ap.add_argument("--rate", type=float, default=1000.0, help="ticks per second")
    ap.add_argument("--duration", type=float, default=math.inf, help="seconds to run")
    ap.add_argument("--clock-offset", type=float, default=0.0,
                    help="add this to every time stamp (s), as another host's clock")
    args = ap.parse_args(argv)
    dt, offset, peer = 1.0 / args.rate, args.clock_offset, address(args.peer)

    def clock() -> float:  # this "robot's" monotonic clock
        return time.monotonic() + offset

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(address(args.listen))
    sock.setblocking(False)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: stop.append(s))

    session = int.from_bytes(struct.pack("<d", time.time())[:4], "little") | 1
    q, qd = [0.1, 0.1], [0.0, 0.0]  # the robot's state
    q_r, qd_r = list(q), [0.0, 0.0]  # held until the first command
    cmd_t1 = cmd_t2 = 0.0  # newest command's send time (local clock), arrival (ours)
    cmd_seq = -1
    stats = {"state_sent": 0, "commands_received": 0, "malformed": 0}

    def take(data: bytes, t_rx: float) -> None:
        nonlocal q_r, qd_r, cmd_t1, cmd_t2, cmd_seq
        c = read_command(data)
        if c is None:
            stats["malformed"] += 1
            return
        stats["commands_received"] += 1
        seq, t1, cq, cqd = c
        if cmd_seq < 0 or t1 > cmd_t1:  # the newest by send time: a restarted local wins
            q_r, qd_r, cmd_t1, cmd_t2, cmd_seq = cq, cqd, t1, t_rx, seq

    epoch = time.monotonic()
    k = 0
    while not stop and k * dt < args.duration:
        due = epoch + k * dt
        # sleep to the tick on the socket: a command is stamped when it arrives
        while not stop and (ahead := due - time.monotonic()) > 0:
            r, _, _ = select.select([sock], [], [], ahead)
            while r:
                try:
                    data = sock.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except ConnectionRefusedError:  # an ICMP error from an earlier send
                    continue
                take(data, clock())
        tau = [KP * (q_r[j] - q[j]) + KD * (qd_r[j] - qd[j]) for j in range(N)]
        t_sample = epoch + offset + k * dt  # the sample is the state at tick k
        try:
            sock.sendto(state_packet(session, k, clock(), t_sample, cmd_t1, cmd_t2, cmd_seq,
                                     q, qd, [0.0] * N, tau), peer)
            stats["state_sent"] += 1
        except (BlockingIOError, ConnectionRefusedError):
            pass  # the local side is not there (yet): UDP just goes on
        for j in range(N):  # semi-implicit Euler of q'' = tau (unit inertia)
            qd[j] += dt * tau[j]
            q[j] += dt * qd[j]
        k += 1
    sock.close()
    print(json.dumps({**stats, "ticks": k, "q": q}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
