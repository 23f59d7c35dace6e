"""The ``telerecon`` command line (also ``python -m telerecon``).

    telerecon list
    telerecon run SCENARIO_OR_TOML [--set KEY=VALUE ...] [--json]
                  [--save FILE.rrd | --headless | --spawn | --serve | --connect URL]

Bad input (an unknown scenario or key, a malformed value or file) prints one
line on stderr and exits with status 2, leaving no output file behind.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from telerecon.api import add_viewer_args, plan_sweep, run_logged, viewer_from_args
from telerecon.config import ConfigError, list_presets, load_scenario, parse_set, valid_keys


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise ConfigError(message)


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="telerecon", description="Reconstruct a remote robot's present state "
                 "from delayed measurements (Shen & Jin 2024 and beyond).")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the bundled scenario presets")
    sub.add_parser("keys", help="list every config key --set accepts")
    run = sub.add_parser("run", help="run a scenario and print its metrics")
    run.add_argument("scenario", help="preset name (see 'telerecon list') or path to a TOML file")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config field, e.g. --set channel.delay=1 (TOML value)")
    run.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_viewer_args(run)
    run.add_argument("--cache", metavar="DIR", default=os.environ.get("TELERECON_CACHE"),
                     help="keep remote trajectories here and replay them when the remote "
                     "config repeats (default: $TELERECON_CACHE, else none)")
    run.add_argument("--chunk", type=int, default=None, metavar="STEPS",
                     help="process the run in chunks of this many steps (default: one chunk)")

    sw = sub.add_parser("sweep", help="run a grid of cases headless; results as Parquet")
    sw.add_argument("scenario", help="preset name or path to a TOML file")
    sw.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2|START:STOP:STEP",
                    help="a swept key; several --grid make a Cartesian product")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    sw.add_argument("--seeds", type=int, default=None, metavar="N",
                    help="repeat every case for seeds sim.seed ... sim.seed + N - 1")
    sw.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                    help="parallel workers (default: this machine's cores)")
    sw.add_argument("--executor", choices=["local", "dask"], default="local")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="dask scheduler to connect to "
                    "(default: start a LocalCluster)")
    sw.add_argument("--out", required=True, metavar="RESULTS.parquet",
                    help="results directory (Parquet parts; resumable)")
    sw.add_argument("--csv", metavar="FILE.csv", help="also write every row to one CSV file")

    rp = sub.add_parser("report", help="run every experiment of the paper and write "
                        "docs/REPRODUCTION.md with its figures")
    rp.add_argument("--out", default="docs", metavar="DIR")
    rp.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="applied to every run (e.g. sim.T=10 for a quick look)")

    sm = sub.add_parser("summarize", help="summary table (and plot) of sweep results")
    sm.add_argument("results", metavar="RESULTS.parquet")
    sm.add_argument("--by", metavar="KEY[,KEY...]", help="swept key(s) to group by (default: "
                    "the first); the first is the plot's x axis, the others split the series")
    sm.add_argument("--plot", metavar="FILE.png", help="plot ISE against the key per method")
    sm.add_argument("--save", metavar="FILE.rrd", help="log the summary to a Rerun recording")
    return ap


def _fmt(v: float | None, spec: str = ".4f") -> str:
    return "-" if v is None else format(v, spec)


def _gain(v: float | list[float]) -> str:
    """A gain as the config holds it: one value, or one per joint."""
    return f"{v:g}" if isinstance(v, int | float) else "[" + ", ".join(f"{x:g}" for x in v) + "]"


def format_table(name: str, description: str, cases: list) -> str:
    lines = [f"scenario {name}: {description}"]
    for res in cases:
        cfg = res.config
        head = (f"d = {cfg.channel.delay:g} s, Kp = {_gain(cfg.local.Kp)}, g = {cfg.sim.gravity:g} "
                f"m/s^2, disturbance = {cfg.disturbance.amplitude:g} N m, SMDO "
                f"{cfg.smdo.variant}, T = {cfg.sim.T:g} s")
        lines += ["", f"[{res.label}] {head}" if res.label else head]
        lines.append(f"  {'method':<10} {'ISE q':>12} {'ISE qd':>12} {'peak|e1| t>2d':>14}  "
                     "status")
        for m, met in res.metrics.items():
            if m in ("smdo", "link"):
                continue
            status = (f"failed: {met['failed']}" if met.get("failed")
                      else f"diverged at t = {met['diverged_at']:.3f} s" if met["diverged"]
                      else "ok")
            lines.append(f"  {m:<10} {_fmt(met['ise_q']):>12} {_fmt(met['ise_qd']):>12} "
                         f"{_fmt(met['peak_q_err']):>14}  {status}")
        sm = res.metrics["smdo"]
        rel = ", ".join(_fmt(v, ".3f") for v in sm["tau_rel_rmse"])
        settled = sm["tau_rel_rmse_settled"]
        extra = f" (t >= 2d: {', '.join(_fmt(v, '.3f') for v in settled)})" if settled else ""
        lines.append(f"  SMDO torque error rms(tau - tau_hat)/rms(tau) per joint: {rel}{extra}")
        link = res.metrics.get("link")
        if link and not cfg.channel.is_constant:
            lines.append(f"  link: {link['sent']} sent, {link['delivered']} delivered, "
                         f"{link['lost']} lost, {link['reordered']} reordered, "
                         f"{link['duplicated']} duplicated; oldest sample in use "
                         f"{link['max_age_s']:g} s")
    lines.append("  (ISE q in rad^2 s, ISE qd in rad^2/s, peak in rad)")
    return "\n".join(lines)


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _cmd_run(args: argparse.Namespace) -> int:
    overrides = parse_set(args.overrides)
    scenario = load_scenario(args.scenario, overrides)
    if args.chunk is not None and args.chunk < 1:
        raise ConfigError("--chunk must be a positive number of steps")
    viewer = viewer_from_args(args, scenario.name)

    def opened(info):
        if info.url:
            print(f"telerecon: web viewer at {info.url}", file=sys.stderr, flush=True)

    done = run_logged(scenario, viewer=viewer, chunk=args.chunk, cache=args.cache,
                      on_open=opened)
    results = done.results
    if args.json:
        out: dict[str, Any] = {"scenario": scenario.name,
                               "config": scenario.config.to_dict(),
                               "elapsed_s": done.elapsed_s}
        if scenario.cases:
            out["cases"] = [{"label": r.label, "set": r.overrides, "config": r.config.to_dict(),
                             "metrics": r.metrics} for r in results]
        else:
            out["metrics"] = results[0].metrics
        print(json.dumps(_json_safe(out)))
    else:
        print(format_table(scenario.name, scenario.description, results))
        print(f"  ran in {done.elapsed_s:.2f} s", flush=True)
    if done.where:
        print(done.where, file=sys.stderr, flush=True)
    if args.serve:
        _serve_forever()
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from telerecon import sweeps as sw

    plan = plan_sweep(args.scenario, sw.parse_grid(args.grid), out=args.out, seeds=args.seeds,
                      workers=args.workers, executor=args.executor, scheduler=args.scheduler,
                      overrides=parse_set(args.overrides), csv=args.csv)
    # refusals before the first line (and before anything is written): then they are the only one
    if args.executor == "dask":
        sw.check_dask(args.scheduler)
    if args.csv:
        sw.check_writable(args.csv, "--csv")
    if args.executor != "dask":  # a Dask run opens it once its scheduler answers
        plan.store.open()
    total = plan.total
    print(f"sweep {plan.scenario.name}: {total} cases in {len(plan.tasks)} tasks (one plant "
          f"trajectory each), {args.workers} {args.executor} worker(s) -> {args.out}",
          file=sys.stderr)
    progress = sw.Progress(total)
    t0 = time.perf_counter()
    try:
        ran = plan.run(progress)
    except KeyboardInterrupt:
        progress.finish()
        plan.write_csv()
        print(f"telerecon: interrupted; {progress.done} of {total} cases are saved in "
              f"{args.out}; run the same command again to finish", file=sys.stderr)
        return 130
    progress.finish()
    elapsed = time.perf_counter() - t0
    plan.write_csv()
    status = plan.table().column("status").to_pylist()
    print(f"done: {ran} task(s) run now, {len(plan.tasks) - ran} already there; {len(status)} "
          f"rows ({status.count('ok')} ok, {status.count('diverged')} diverged, "
          f"{status.count('failed')} failed) in {elapsed:.1f} s", file=sys.stderr)
    return 0


def _cmd_summarize(args: argparse.Namespace) -> int:
    from telerecon import summary
    from telerecon import sweeps as sw

    if args.plot and not args.plot.endswith(".png"):
        raise ConfigError(f"--plot expects a .png file name, got {args.plot!r}")
    if args.save and not args.save.endswith(".rrd"):
        raise ConfigError(f"--save expects a .rrd file name, got {args.save!r}")
    by, rows = summary.summarize(sw.read_results(args.results), args.by)
    print(summary.format_summary(by, rows))
    if args.plot:
        summary.plot_summary(by, rows, args.plot)
        print(f"plot saved to {args.plot}", file=sys.stderr)
    if args.save:
        summary.log_summary(by, rows, args.save)
        print(f"summary recording saved to {args.save}", file=sys.stderr)
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from telerecon.report import generate

    sets = parse_set(args.overrides)
    load_scenario("ideal", sets)  # bad overrides fail here, before anything runs
    cmd = "telerecon report" + "".join(f" --set {s}" for s in args.overrides) + (
        f" --out {args.out}" if args.out != "docs" else "")
    t0 = time.perf_counter()
    generate(args.out, sets, command=cmd)
    print(f"report written to {Path(args.out) / 'REPRODUCTION.md'} in "
          f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


def _serve_forever() -> None:
    """Keep the process (and with it the web viewer) alive until Ctrl-C."""
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
        if args.command == "list":
            for name, desc in list_presets():
                print(f"{name:<26} {desc}")
            return 0
        if args.command == "keys":
            print("\n".join(valid_keys()))
            return 0
        if args.command == "sweep":
            return _cmd_sweep(args)
        if args.command == "summarize":
            return _cmd_summarize(args)
        if args.command == "report":
            return _cmd_report(args)
        return _cmd_run(args)
    except (ConfigError, FileNotFoundError) as e:
        print(f"telerecon: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("telerecon: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
