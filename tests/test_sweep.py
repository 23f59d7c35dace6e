"""Headless sweeps: same rows as single runs, executors agree, resume after SIGKILL.

Sweeps with one worker run in this process (``cli`` calls ``telerecon.cli.main``);
those with a worker pool or a Dask cluster run as real processes.  A sweep under
SIGKILL and Ctrl-C, and its resume, are tests/test_sweep_signals.py's.
"""

import json
import os
import subprocess
import sys
import time

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from telerecon import summary
from telerecon import sweeps as sw
from telerecon.config import ConfigError, load_scenario

GRID = ["channel.delay=0.5,1", "sim.seed=0,1"]
#: rows per compare case: its methods, the paper's and the naive baselines
N_METHODS = len(load_scenario("compare").config.local.methods)
#: the rows-equal-single-runs sweeps run a plug-in observer beside compare's methods: the
#: workers (forked for the local pool, spawned by Dask) must load it by its module's name
PLUGIN = "telerecon.scenarios.plugin_smith"
METHODS = [*load_scenario("compare").config.local.methods, "smith"]
SETS = ["sim.T=4", "disturbance.amplitude=0.02", f"local.plugins={PLUGIN}",
        f"local.methods={','.join(METHODS)}"]


def proc(*args, timeout=600, **kw):
    return subprocess.run([sys.executable, "-m", "telerecon", *args], capture_output=True,
                          text=True, timeout=timeout, **kw)


def _sweep_args(out, *extra):
    args = ["sweep", "compare", "--out", str(out)]
    for g in GRID:
        args += ["--grid", g]
    for s in SETS:
        args += ["--set", s]
    return [*args, *extra]


def _rows(out):
    t = sw.read_results(out)
    return {(r["channel.delay"], r["seed"], r["method"]): r for r in t.to_pylist()}


@pytest.fixture(scope="module")
def single_runs(cli):
    """The four cases as single `run --json` calls (the plug-in registered for them only,
    as tests/test_api.py's ``plugins`` fixture does)."""
    from telerecon.local import registry

    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
        mp.delitem(sys.modules, PLUGIN, raising=False)
        for d in (0.5, 1.0):
            for seed in (0, 1):
                p = cli("run", "compare", "--json", "--headless", "--set",
                        f"channel.delay={d}", "--set", f"sim.seed={seed}",
                        *sum((["--set", s] for s in SETS), []))
                assert p.returncode == 0, p.stderr
                out[d, seed] = json.loads(p.stdout)["metrics"]
    return out


@pytest.mark.process
@pytest.mark.parametrize("executor", ["local", "dask"])
def test_sweep_rows_equal_single_runs(tmp_path, single_runs, executor):
    """With a plug-in beside the built-in methods: its rows too are its single runs'.
    And a Dask sweep leaves no scratch space behind (the rough edge a newcomer found):
    Dask's scratch space goes to its temporary-directory, else TMPDIR; set to the
    working directory (where it was found), it must still not be used."""
    cwd, tmp = tmp_path / "cwd", tmp_path / "tmp"
    cwd.mkdir()
    tmp.mkdir()
    env = ({**os.environ, "TMPDIR": str(tmp), "DASK_TEMPORARY_DIRECTORY": str(cwd)}
           if executor == "dask" else None)
    out = cwd / "res.parquet"
    p = proc(*_sweep_args(out, "--workers", "2", "--executor", executor, "--csv",
                         str(cwd / "res.csv")), cwd=cwd, env=env)
    assert p.returncode == 0, p.stderr
    if executor == "dask":
        assert sorted(q.name for q in cwd.iterdir()) == ["res.csv", "res.parquet"]  # no scratch
        # the workers' scratch folder was made in TMPDIR, and removed
        assert not list(tmp.iterdir()), list(tmp.iterdir())
    rows = _rows(out)
    assert len(rows) == 4 * len(METHODS)  # 4 cases x the methods, no duplicates
    # the plug-in ran in the workers: a row of numbers for each case
    assert all(rows[d, seed, "smith"]["ise_q"] > 0 for d in (0.5, 1.0) for seed in (0, 1))
    for (d, seed, m), r in rows.items():
        met = single_runs[d, seed][m]
        for col in ("ise_q", "ise_qd", "peak_q_err", "diverged", "diverged_at"):
            assert r[col] == met[col], (d, seed, m, col)
        assert r["tau_rel_rmse"] == single_runs[d, seed]["smdo"]["tau_rel_rmse"]
        assert r["status"] == ("diverged" if met["diverged"] else "ok")
        assert r["error"] is None and r["elapsed_s"] > 0
    assert (cwd / "res.csv").read_text().count("\n") == len(rows) + 1  # and a header


def test_seeds_and_ranges_expand():
    sc = load_scenario("compare")
    grid = sw.parse_grid(["channel.delay=0.25:1:0.25", "local.Kp=1,20"])
    assert grid["channel.delay"] == [0.25, 0.5, 0.75, 1.0]
    cases = sw.expand(sc, grid, seeds=3)
    assert len(cases) == 4 * 2 * 3
    tasks = sw.group(cases)
    assert len(tasks) == 3  # one plant trajectory per seed; delays and gains share it
    assert len({c.case_id for c in cases}) == len(cases)
    with pytest.raises(ConfigError, match="did you mean 'channel.delay'"):
        sw.parse_grid(["channel.dely=1,2"])
    with pytest.raises(ConfigError, match="START <= STOP"):
        sw.parse_grid(["channel.delay=2:1:0.5"])


def test_a_sweep_simulates_one_plant_per_remote_config():
    """delay_sweep's 32 cases are two plants (one per gravity), as before the remote key
    was made of what the remote reads; link and local keys add none, the forward link
    does (the commands reach the robot across it)."""
    sc = load_scenario("delay_sweep", validate_cases=False)
    assert [len(t.cases) for t in sw.group(sw.expand(sc, {}, None))] == [16, 16]
    link_local = {"channel.jitter": [0.0, 0.01], "channel.loss": [0.0, 0.1],
                  "local.Kp": [1.0, 20.0], "local.methods": [["twin"], ["hold"]]}
    assert len(sw.group(sw.expand(sc, link_local, None))) == 2
    assert len(sw.group(sw.expand(sc, {"channel.forward.delay": [0.0, 0.5]}, None))) == 4
    assert len(sw.group(sw.expand(sc, {}, 3))) == 6


def test_failed_case_is_a_row_and_the_rest_finish(cli, tmp_path):
    out = tmp_path / "res.parquet"
    p = cli("sweep", "compare", "--grid", "channel.delay=0.5,-1,abc", "--set", "sim.T=3",
            "--out", str(out), "--workers", "1")
    assert p.returncode == 0, p.stderr
    rows = sw.read_results(out).to_pylist()
    assert len(rows) == 3 * N_METHODS
    # a column that mixes numbers and words is text throughout
    by = {(r["channel.delay"], r["method"]): r for r in rows}
    assert all(by["0.5", m]["status"] == "ok" for m in ("proposed", "no_torque", "hgp"))
    assert by["-1", "proposed"]["status"] == "failed"
    assert "channel.delay must be non-negative" in by["-1", "proposed"]["error"]
    # a failed row keeps the seed its case would have run with, also when it is not swept
    seed = load_scenario("compare").config.sim.seed
    assert {r["seed"] for r in rows} == {seed}
    assert "channel.delay must be a number" in by["abc", "hgp"]["error"]


def test_a_different_sweep_into_the_same_directory_is_refused(cli, tmp_path):
    out = tmp_path / "res.parquet"
    assert cli("sweep", "compare", "--set", "sim.T=2", "--grid", "channel.delay=0.5",
               "--out", str(out), "--workers", "1").returncode == 0
    p = cli("sweep", "compare", "--set", "sim.T=2", "--grid", "channel.delay=0.25",
            "--out", str(out), "--workers", "1")
    assert p.returncode == 2 and "different sweep" in p.stderr


def test_summary_is_computed_from_the_file(cli, tmp_path):
    out = tmp_path / "res.parquet"
    assert cli("sweep", "compare", "--grid", "channel.delay=0.5,1", "--grid",
               "local.hgp_theta=0.3,3", "--set", "sim.T=4", "--out", str(out),
               "--workers", "1").returncode == 0
    table = sw.read_results(out)
    by, rows = summary.summarize(table, "channel.delay")
    assert by == ["channel.delay"]
    hgp05 = next(r for r in rows if r["channel.delay"] == 0.5 and r["method"] == "hgp")
    raw = [r for r in table.to_pylist() if r["channel.delay"] == 0.5 and r["method"] == "hgp"]
    ok = [r["ise_q"] for r in raw if r["status"] == "ok"]
    assert hgp05["n"] == 2 and hgp05["diverged"] == 1  # theta = 3 blows up
    assert hgp05["mean_ise_q"] == pytest.approx(sum(ok) / len(ok))
    p = cli("summarize", str(out), "--by", "channel.delay", "--plot", str(tmp_path / "s.png"),
            "--save", str(tmp_path / "s.rrd"))
    assert p.returncode == 0, p.stderr
    assert "proposed" in p.stdout and (tmp_path / "s.png").stat().st_size > 1000
    from telerecon import rrread

    t, v = rrread.read_scalars(tmp_path / "s.rrd", "summary/median/proposed",
                               timeline="channel.delay")
    assert len(t) == 2
    p = cli("summarize", str(tmp_path / "nothing"))
    assert p.returncode == 2 and "no results" in p.stderr


def test_dask_without_the_extra_is_a_clear_error(tmp_path, monkeypatch, cli):
    """In process: every import of ``distributed`` fails, as where the extra is missing."""
    import builtins

    real = builtins.__import__

    def fake(name, *a, **k):
        if name.startswith("distributed"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    p = cli("sweep", "compare", "--set", "sim.T=2", "--executor", "dask", "--out",
            str(tmp_path / "r"))
    assert p.returncode == 2
    assert "pip install -e '.[dask]'" in p.stderr and "Traceback" not in p.stderr


def test_an_unreachable_scheduler_is_one_line_and_leaves_nothing(cli, tmp_path):
    out = tmp_path / "sub" / "res.parquet"
    t0 = time.perf_counter()
    p = cli("sweep", "compare", "--set", "sim.T=2", "--executor", "dask", "--scheduler",
            "tcp://127.0.0.1:1", "--out", str(out))
    took = time.perf_counter() - t0
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("telerecon: error: --scheduler "
                                                            "tcp://127.0.0.1:1: cannot reach")
    assert not (tmp_path / "sub").exists()  # no directory, manifest or part
    assert took < 30  # not a minute of Dask's retries
    p = cli("sweep", "compare", "--set", "sim.T=2", "--executor", "dask", "--scheduler",
            "127.0.0.1:notaport", "--out", str(out))
    assert p.returncode == 2 and "not an address like tcp://HOST:8786" in p.stderr


def test_summarize_refuses_what_is_not_results(cli, tmp_path):
    rrd = tmp_path / "run.rrd"
    assert cli("run", "compare", "--set", "sim.T=0.2", "--set", "channel.delay=0.1", "--save",
               str(rrd)).returncode == 0
    (tmp_path / "a.toml").write_text("[sim]\nT = 1\n")
    (tmp_path / "a.csv").write_text("method,ise_q\nproposed,1\n")
    pq.write_table(pa.table({"x": [1, 2]}), tmp_path / "other.parquet")
    broken = tmp_path / "broken.parquet"
    broken.mkdir()
    (broken / "part-0.parquet").write_bytes(b"PAR1 not really")
    for f, says in [("run.rrd", "is not a Parquet file of sweep results"),
                    ("a.toml", "is not a Parquet file of sweep results"),
                    ("a.csv", "is not a Parquet file of sweep results"),
                    ("other.parquet", "is not telerecon sweep results (no column 'method'"),
                    ("broken.parquet", "part-0.parquet is not a Parquet file")]:
        p = cli("summarize", str(tmp_path / f))
        assert p.returncode == 2, (f, p.stderr)
        assert p.stderr.count("\n") == 1 and p.stderr.startswith("telerecon: error: "), f
        assert says in p.stderr, (f, p.stderr)
        assert p.stdout == ""


def test_a_results_directory_from_before_the_rename_resumes(cli, tmp_path):
    out = tmp_path / "res.parquet"
    args = ["sweep", "compare", "--set", "sim.T=2", "--set", "local.methods=proposed,hgp",
            "--grid", "channel.delay=0.5,1", "--seeds", "2", "--out", str(out), "--workers", "1"]
    assert cli(*args).returncode == 0
    first = sorted(out.glob("part-*.parquet"))
    first[0].unlink()  # one task left to do
    os.replace(out / "_sweep.json", out / "sweep.json")  # as an older telerecon wrote it
    p = cli(*args)
    assert p.returncode == 0, p.stderr
    assert "1 task(s) run now, 1 already there" in p.stderr
    assert (out / "_sweep.json").is_file() and not (out / "sweep.json").exists()
    assert len(pq.read_table(out)) == 2 * 2 * 2  # delays x seeds x methods


@pytest.mark.parametrize("where", ["out", "csv"])
@pytest.mark.parametrize("bad", ["/proc/telerecon/res", "/sys/telerecon-res", "LONG"])
def test_unwritable_places_are_one_line_before_anything_runs(cli, tmp_path, where, bad):
    bad = str(tmp_path / ("a" * 300) / "res") if bad == "LONG" else bad
    out = tmp_path / "res.parquet"
    args = ["sweep", "compare", "--set", "sim.T=2", "--workers", "1"]
    args += ["--out", bad] if where == "out" else ["--out", str(out), "--csv", bad + ".csv"]
    p = cli(*args)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and p.stderr.startswith(f"telerecon: error: --{where} ")
    assert len(p.stderr) < 500  # the 300-character name is cut
    assert not out.exists() and list(tmp_path.iterdir()) == []
