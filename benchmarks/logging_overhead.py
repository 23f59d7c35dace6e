"""Logging overhead: the 100 s ``ideal`` scenario with all methods, logged to each sink.

Every run happens in this process, after a warm-up run that pays numba's
compile/cache load, and the best of ``--repeat`` is compared with a run
without logging timed here too:

* ``--save``: the ratio (goal <= 1.3) and the file's size (goal <= 50 MB);
* ``--serve``: the same run streamed to the served web viewer (Rerun's server
  as a child process), with and without the server's start; then a real client (``rerun URL
  --save``) downloads what the server holds, which must be within 1.5x of the
  ``--save`` file;
* ``--connect``: streamed to a running Rerun server (``rerun --serve-grpc``);
* ``--realtime``: a run paced to wall-clock time takes as long as it
  simulates, so only its size is compared, on a 10 s run: ``--save
  --realtime`` and ``--serve --realtime`` (downloaded) against ``--save``.

    python benchmarks/logging_overhead.py [--repeat 3] [--no-realtime]
"""

from __future__ import annotations

import argparse
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from telerecon import api
from telerecon.config import load_scenario
from telerecon.engine import run_cases, scenario_cases
from telerecon.local.registry import PAPER
from telerecon.sinks import rerun_binary


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, timeout: float = 15.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"nothing listens on port {port}")


def download(grpc_url: str, out: Path, settle: float = 1.0) -> int:
    """Save what a Rerun server holds with the real client; its size in bytes."""
    client = subprocess.Popen([rerun_binary(), grpc_url, "--save", str(out), "--port", "0",
                               "--bind", "127.0.0.1"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    size, still = -1, 0.0
    while still < settle:  # until the file stops growing
        time.sleep(0.2)
        new = out.stat().st_size if out.exists() else -1
        still = still + 0.2 if new == size and new > 0 else 0.0
        size = new
    client.send_signal(signal.SIGINT)
    try:
        client.wait(10)
    except subprocess.TimeoutExpired:  # seen once on a loaded machine: the file is complete
        client.kill()
        client.wait()
    return out.stat().st_size


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-realtime", action="store_true", help="skip the two 10 s paced runs")
    args = ap.parse_args()
    # the paper's three methods, as the figure has always been defined
    scenario = load_scenario("ideal", {"local.methods": list(PAPER)})
    cases = scenario_cases(scenario)
    server = subprocess.Popen([rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port",
                               str(cport := free_port()), "--server-memory-limit", "4GiB"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_listening(cport)
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            path = tmp / "ideal.rrd"
            run_cases(cases)  # warm-up: numba cache load, MuJoCo model compile
            times: dict[str, list[float]] = {k: [] for k in ("plain", "save", "serve", "connect",
                                                             "serve_run")}
            served = 0
            for _ in range(args.repeat):
                times["plain"].append(timed(lambda: run_cases(cases)))
                times["save"].append(timed(
                    lambda: api.run(scenario, viewer=api.Viewer(save=str(path)))))
                times["connect"].append(timed(lambda: api.run(scenario, viewer=api.Viewer(
                    connect=f"rerun+http://127.0.0.1:{cport}/proxy"))))
                box = []
                v = api.Viewer(serve=True, web_port=free_port(), grpc_port=free_port())
                times["serve"].append(timed(
                    lambda: box.append(api.run_logged(scenario, viewer=v))))  # noqa: B023
                times["serve_run"].append(box[0].elapsed_s)
                if not served:
                    served = download(f"rerun+http://127.0.0.1:{v.grpc_port}/proxy",
                                      tmp / "served.rrd")
                box[0].stop()
            saved = path.stat().st_size
            rt = {}
            if not args.no_realtime:
                short = load_scenario("ideal", {"sim.T": 10.0, "local.methods": list(PAPER)})
                api.run(short, viewer=api.Viewer(save=str(tmp / "short.rrd")))
                rt["save"] = (tmp / "short.rrd").stat().st_size
                api.run(short, viewer=api.Viewer(save=str(tmp / "rt.rrd"), realtime=True))
                rt["save_rt"] = (tmp / "rt.rrd").stat().st_size
                v = api.Viewer(serve=True, realtime=True, web_port=free_port(),
                               grpc_port=free_port())
                run = api.run_logged(short, viewer=v)
                rt["serve_rt"] = download(f"rerun+http://127.0.0.1:{v.grpc_port}/proxy",
                                          tmp / "served_rt.rrd")
                run.stop()
    finally:
        server.terminate()
        server.wait(10)
    best = {k: min(v) for k, v in times.items()}
    print(f"{'ideal, 100 s, 3 methods':<34} {'seconds':>8} {'ratio':>6}")
    for key, label in (("plain", "no logging"), ("save", "--save (rrd)"),
                       ("serve", "--serve (server start incl.)"),
                       ("serve_run", "--serve (the run alone)"), ("connect", "--connect")):
        r = best[key] / best["plain"]
        goal = "" if key == "plain" else f"  (goal <= 1.3) {'OK' if r <= 1.3 else 'MISS'}"
        print(f"  {label:<32} {best[key]:8.3f} {r:6.3f}{goal}")
    print(f"recording size {saved / 1e6:.1f} MB  (goal <= 50 MB)  "
          f"{'OK' if saved <= 50e6 else 'MISS'}")
    r = served / saved
    print(f"served, as a client downloads it: {served / 1e6:.1f} MB, {r:.2f}x the --save file "
          f"(goal <= 1.5)  {'OK' if r <= 1.5 else 'MISS'}")
    if rt:
        for key, label in (("save_rt", "--save --realtime"),
                           ("serve_rt", "--serve --realtime, downloaded")):
            r = rt[key] / rt["save"]
            print(f"10 s run, {label}: {rt[key] / 1e6:.2f} MB, {r:.2f}x --save "
                  f"({rt['save'] / 1e6:.2f} MB)  (goal <= 1.5)  {'OK' if r <= 1.5 else 'MISS'}")


if __name__ == "__main__":
    main()
