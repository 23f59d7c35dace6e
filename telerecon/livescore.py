"""Scoring a live run, after it: the files the three processes wrote, read by column name.

The remote writes its true trajectory (``--truth``,
:data:`telerecon.remote.live.TRUTH`), the local side its estimates
(``--estimates``, :func:`telerecon.local.node.estimate_schema`), the relay
and the receivers their packet logs (:data:`telerecon.channel.relay.PACKET_LOG`,
:data:`telerecon.channel.realtime.RX_LOG`).  Each schema is declared beside
its writer; this module finds every column through it, never by offset.
The estimates are aligned with the truth on their time stamps (the local
process never reads the truth) and scored with the same
:class:`~telerecon.metrics.MethodScore` as ``telerecon run``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from telerecon.channel import realtime as rt
from telerecon.config import Config

#: the transport join looks at no more packets than this
EXCESS_SAMPLE = 1_000_000


def lazy_imports() -> None:
    """The modules this module's functions import when called (numba's among them): kept
    beside them, for ``live --lockstep``'s prefetch (telerecon/live.py ``_Prefetch``)."""
    import telerecon.channel.relay  # noqa: F401
    import telerecon.engine  # noqa: F401
    import telerecon.local.node  # noqa: F401
    import telerecon.metrics  # noqa: F401
    import telerecon.remote.live  # noqa: F401


def _meta(path: Path) -> dict:
    with open(str(path) + ".json") as f:
        return json.load(f)


def estimate_methods(tmp: Path) -> list[str]:
    return _meta(tmp / "estimates.f64")["methods"]


def layouts(cfg: Config, methods: list[str]) -> tuple[dict, dict]:
    """The (truth, estimates) column layouts of a run of ``cfg`` with ``methods``."""
    from telerecon.local.node import estimate_schema
    from telerecon.remote.live import TRUTH

    n = len(cfg.sim.q0)
    return TRUTH.layout(n), estimate_schema(methods).layout(n)


def aligned(cfg: Config, tmp: Path, chunk: int | None = None):
    """(truth rows, estimate rows) on common ticks, matched by time stamp, a chunk of
    estimates at a time (memory bounded by ``chunk``, whatever the run's length).

    Yields (truth, estimates) pairs; the files are memory-mapped.
    """
    from telerecon.engine import STREAM_CHUNK
    from telerecon.local.node import estimate_schema
    from telerecon.remote.live import TRUTH

    chunk = chunk or STREAM_CHUNK
    n = len(cfg.sim.q0)
    mt, me = _meta(tmp / "truth.f64"), _meta(tmp / "estimates.f64")
    truth = rt.read_rows(str(tmp / "truth.f64"), TRUTH.width(n))
    est = rt.read_rows(str(tmp / "estimates.f64"), estimate_schema(me["methods"]).width(n))
    if not len(truth):
        return
    tc, ec = layouts(cfg, me["methods"])
    dt = cfg.sim.dt
    # the truth's tick for each estimate: the same instant on the shared clock (the
    # remote's stamps are on its clock: its offset, known here, takes them back)
    k0, k1 = int(truth[0, tc["tick"]]), int(truth[-1, tc["tick"]])
    t_true0 = truth[0, tc["t_sample"]] - mt.get("offset", 0.0)
    for lo in range(0, len(est), chunk):
        e = np.asarray(est[lo:lo + chunk])
        k = np.rint((e[:, ec["t"]] - t_true0) / dt).astype(np.int64) + k0
        ok = (k >= k0) & (k <= k1)
        if ok.any():
            yield np.asarray(truth[k[ok] - k0]), e[ok]


def _col(rows: np.ndarray, where: int | slice) -> np.ndarray:
    return np.ascontiguousarray(rows[:, where])


def score_live(cfg: Config, tmp: Path, remote_stats: dict, local_stats: dict,
               link_stats: dict, lockstep: bool) -> dict[str, Any]:
    from telerecon.metrics import MethodScore, SMDOScore

    n = len(cfg.sim.q0)
    methods = estimate_methods(tmp)
    tc, ec = layouts(cfg, methods)
    dt, d = cfg.sim.dt, cfg.channel.delay
    scores = {m: MethodScore(dt, d, cfg.metrics.diverge_threshold) for m in methods}
    smdo = SMDOScore(n, dt, d)
    ticks = 0
    for tr, est in aligned(cfg, tmp):
        t = tr[:, tc["tick"]] * dt  # the sim time of each tick, as run's t = i dt
        q, qd = _col(tr, tc["q"]), _col(tr, tc["qd"])
        for m in methods:
            scores[m].add(t, q, qd, _col(est, ec[f"x1/{m}"]), _col(est, ec[f"x2/{m}"]))
        smdo.add(t, _col(tr, tc["tau"]), _col(tr, tc["tau_hat"]))
        ticks += len(tr)
    metrics: dict[str, Any] = {m: s.result() for m, s in scores.items()}
    metrics["smdo"] = smdo.result()
    down = link_stats["down"]
    rx = local_stats["receive"]
    metrics["link"] = {"sent": down["sent"], "delivered": rx["delivered"], "lost": down["lost"],
                       "in_flight": down["sent"] - rx["delivered"] - down["lost"],
                       "duplicated": down["duplicated"], "reordered": rx["reordered"],
                       "max_age_s": rx["max_age_s"]}
    metrics["realtime"] = realtime_metrics(tmp, remote_stats, local_stats, link_stats,
                                           lockstep)
    metrics["realtime"]["aligned_ticks"] = ticks
    return {"scenario": None, "metrics": metrics}


def _excess(relay_log: Path, rx_log: Path, skew: float = 0.0) -> dict[str, float | None]:
    """What the sockets and the relay added beyond the emulated delay (ms), per packet.

    The relay logs (seq, t_send, emulated delay, t_out) of each copy it
    forwards; the receiver (seq, t_send, t_recv), t_recv the kernel's arrival
    stamp.  A packet's send time is its own (the sender's clock read as it
    sent), so it is the key: excess = t_recv - t_send - delay - skew, where
    ``skew`` (s) is the receiver's clock minus the sender's: the remote's
    emulated ``--clock-offset`` is known here, and two stamps of two clocks
    differ by it (it read -5000 ms with a 5 s offset).  Packets the relay
    forwarded twice (duplicates) are left out: which copy came is not known.
    """
    from telerecon.channel.relay import PACKET_LOG

    none = {"p50_ms": None, "p99_ms": None}
    if not (relay_log.exists() and rx_log.exists()):
        return none
    rc, xc = PACKET_LOG.layout(0), rt.RX_LOG.layout(0)  # no per-joint columns
    r = rt.read_rows(str(relay_log), PACKET_LOG.width(0))
    x = rt.read_rows(str(rx_log), rt.RX_LOG.width(0))
    if not len(r) or not len(x):
        return none
    # a long run is judged on every k-th sequence number (at most ~1e6 packets): memory
    # stays bounded, and the quantiles of a million packets are the run's to 0.1 %
    stride = -(-len(x) // EXCESS_SAMPLE)
    if stride > 1:
        def every(a, seq):
            return np.concatenate([c[c[:, seq] % stride == 0]
                                   for c in (np.asarray(a[i:i + EXCESS_SAMPLE])
                                             for i in range(0, len(a), EXCESS_SAMPLE))])
        r, x = every(r, rc["seq"]), every(x, xc["seq"])
    r_send, x_send = rc["t_send"], xc["t_send"]
    keys, counts = np.unique(r[:, r_send], return_counts=True)
    once = r[np.isin(r[:, r_send], keys[counts == 1])]
    once = once[np.argsort(once[:, r_send])]
    pos = np.clip(np.searchsorted(once[:, r_send], x[:, x_send]), 0, len(once) - 1)
    hit = once[pos, r_send] == x[:, x_send]
    ex = x[hit, xc["t_recv"]] - x[hit, x_send] - once[pos[hit], rc["delay"]] - skew
    if not len(ex):
        return none
    return {"p50_ms": round(float(np.quantile(ex, 0.5)) * 1e3, 3),
            "p99_ms": round(float(np.quantile(ex, 0.99)) * 1e3, 3),
            "max_ms": round(float(ex.max()) * 1e3, 3), "packets": int(len(ex))}


def realtime_metrics(tmp: Path, remote: dict, local: dict, link: dict, lockstep: bool) -> dict:
    def proc(s: dict) -> dict:
        out = {k: s.get(k) for k in ("ticks", "deadline_misses", "lateness_p50_ms",
                                     "lateness_p99_ms", "lateness_max_ms", "cpu_fraction",
                                     "slice_us", "malformed_dropped")}
        if "logging" in s:  # a side that logged to Rerun: what its logging thread dropped
            out["logging"] = s["logging"]
        return out

    out = {"mode": "lockstep" if lockstep else "realtime", "remote": proc(remote),
           "local": {**proc(local), **{k: local[k] for k in ("clock", "operator")
                                        if k in local}},
           "link": {"rt_priority": link.get("rt_priority"), "slice_us": link.get("slice_us"),
                    "cpu_fraction": link.get("cpu_fraction"),
                    "malformed_dropped": link["up"]["malformed_dropped"]
                    + link["down"]["malformed_dropped"],
                    "release_late_p50_ms": link["down"]["release_late_p50_ms"],
                    "release_late_p99_ms": link["down"]["release_late_p99_ms"]}}
    if local.get("clock") is not None:  # --clock sync: the offset the local side estimated
        out["local"]["clock"] = local["clock"]
    if not lockstep:
        # the remote's stamps are its clock's: true time plus its emulated offset
        offset = _meta(tmp / "truth.f64").get("offset", 0.0)
        out["transport_added_down"] = _excess(tmp / "relay.down", tmp / "states.f64", -offset)
        out["transport_added_up"] = _excess(tmp / "relay.up", tmp / "commands.f64", offset)
    for side in ("remote", "local"):
        s = out[side]
        s["deadline_miss_fraction"] = (round(s["deadline_misses"] / s["ticks"], 6)
                                       if s.get("ticks") else None)
    return out
