"""``reference.kind = "file"``: a recorded reference read from CSV or Parquet, interpolated.

The file is read for real (numpy for CSV, pyarrow for Parquet), the runs go
through MuJoCo, and the command-line ones run as real processes.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from telerecon.config import ConfigError, apply_overrides, load_scenario
from telerecon.remote.reference import FileReference, PaperReference, read_reference_file


def write_csv(path: Path, t, q, names=None) -> Path:
    """A CSV of ``t`` and q_r0, q_r1, ... written with repr, so every double round-trips."""
    q = np.asarray(q, dtype=float).reshape(len(t), -1)
    names = names or ["t", *(f"q_r{j}" for j in range(q.shape[1]))]
    rows = [",".join(names)]
    rows += [",".join(repr(float(v)) for v in (tk, *qk)) for tk, qk in zip(t, q, strict=True)]
    path.write_text("\n".join(rows) + "\n")
    return path


def write_parquet(path: Path, t, q) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    q = np.asarray(q, dtype=float).reshape(len(t), -1)
    cols = {"t": np.asarray(t, dtype=float), **{f"q_r{j}": q[:, j] for j in range(q.shape[1])}}
    pq.write_table(pa.table(cols), path)
    return path


def paper_samples(T: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(round(T / h) + 1) * h
    return t, PaperReference()(t)[0]


def bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=float).tobytes()


# ----------------------------------------------------------------- reading and interpolating


def test_csv_and_parquet_of_the_same_samples_are_the_same_reference(tmp_path):
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.001, 0.1, 300))
    q = rng.normal(size=(300, 3)) * 1e3 ** rng.uniform(-3, 1, size=(300, 3))
    a = read_reference_file(str(write_csv(tmp_path / "r.csv", t, q)))
    b = read_reference_file(str(write_parquet(tmp_path / "r.parquet", t, q)))
    assert bits(a.t) == bits(b.t) == bits(t) and bits(a.q) == bits(b.q) == bits(q)
    times = rng.uniform(-1, t[-1] + 1, 1000)
    for x, y in zip(a(times), b(times), strict=True):
        assert bits(x) == bits(y)


def test_interpolation_slope_and_held_ends():
    ref = FileReference(np.array([1.0, 2.0, 4.0]), np.array([[0.0, 1.0], [1.0, 1.0],
                                                             [-1.0, 3.0]]))
    q, qd = ref(np.array([0.0, 1.0, 1.5, 2.0, 3.0, 3.5, 4.0, 9.0]))
    np.testing.assert_array_equal(q, [[0, 1], [0, 1], [0.5, 1], [1, 1], [0, 2], [-0.5, 2.5],
                                      [-1, 3], [-1, 3]])
    # qd_r is the slope of the segment the time falls in (right-continuous at a sample),
    # and 0 where a sample is held, before the first and from the last on
    np.testing.assert_array_equal(qd, [[0, 0], [1, 0], [1, 0], [-1, 1], [-1, 1], [-1, 1],
                                       [0, 0], [0, 0]])


def test_the_slope_integrates_to_the_interpolated_angle():
    """qd_r is the derivative of the q_r actually commanded: sum(qd dt) reproduces q.

    The samples sit on the grid, so a left sum of a right-continuous slope is exact up
    to rounding; a left-continuous slope (or any smoothed one) would miss by about
    |jump of slope| dt = 1e-3 rad per sample.
    """
    rng = np.random.default_rng(3)
    dt = 1e-4
    k = np.concatenate([[0], np.cumsum(rng.integers(500, 2000, 40))])
    ref = FileReference(k * dt, rng.normal(size=(41, 2)))
    grid = np.arange(k[-1] + 1) * dt
    q, qd = ref(grid)
    q_int = q[0] + np.concatenate([[[0, 0]], np.cumsum(qd[:-1] * dt, axis=0)])
    assert np.abs(q_int - q).max() < 1e-9


def test_single_times_give_the_same_bits_as_a_whole_array():
    rng = np.random.default_rng(11)
    # 120 segments of 1 ms to 0.3 s: some 18 000 single evaluations (500 took four times
    # as long and reached no other branch)
    t = np.cumsum(rng.uniform(1e-3, 0.3, 120))
    ref = FileReference(t, rng.normal(size=(120, 7)))
    # the times a run at dt = 1 ms evaluates, plus the samples themselves and beyond the ends
    times = np.concatenate([np.arange(round(t[-1] * 1000) + 50) * 0.001, t, [-5.0, 1e9]])
    q_all, qd_all = ref(times)
    for k, tk in enumerate(times):
        q1, qd1 = ref(np.array([tk]))
        assert q1.shape == qd1.shape == (1, 7)
        assert bits(q1[0]) == bits(q_all[k]) and bits(qd1[0]) == bits(qd_all[k]), tk
    # and a chunked evaluation (what run does) too
    parts = [ref(c) for c in np.array_split(times, 37)]
    assert bits(np.concatenate([p[0] for p in parts])) == bits(q_all)
    assert bits(np.concatenate([p[1] for p in parts])) == bits(qd_all)


def test_the_samples_are_reproduced_exactly():
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.01, 1, 50))
    q = rng.normal(size=(50, 2))
    assert bits(FileReference(t, q)(t)[0]) == bits(q)


def test_crlf_line_ends_comments_spaces_and_integers_are_read(tmp_path):
    p = tmp_path / "r.csv"
    p.write_bytes(b"\xef\xbb\xbft, q_r0\r\n# a comment\r\n0, 1\r\n 2 ,1.5e-1\r\n")
    ref = read_reference_file(str(p))
    assert ref.t.tolist() == [0.0, 2.0] and ref.q.tolist() == [[1.0], [0.15]]


EXAMPLE = Path(__file__).resolve().parents[1] / "scenarios" / "references" / "wave.csv"


def test_the_example_file_runs_from_the_repository_root():
    """The command docs/GUIDE.md shows ("Any arm"), with the example file, for real."""
    r = telerecon("run", "ideal", "--headless", "--json", "--set", "sim.T=20", "--set",
                  "channel.delay=1", "--set", "sim.gravity=0", "--set",
                  "local.methods=proposed,extrapolate,twin", "--set", "reference.kind=file",
                  "--set", "reference.file=scenarios/references/wave.csv", cwd=EXAMPLE.parents[2])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["config"]["reference"]["file"] == str(EXAMPLE)
    ref = read_reference_file(str(EXAMPLE))
    assert ref.t[0] == 0 and ref.t[-1] == 20 and ref.n_joints == 2
    m = out["metrics"]
    assert all(np.isfinite(m[k]["ise_q"]) for k in ("proposed", "extrapolate", "twin"))
    # the twin models the PD following this very file: far ahead of the baseline
    assert m["twin"]["ise_q"] < 0.01 * m["extrapolate"]["ise_q"]


def test_other_columns_are_ignored_and_joint_columns_may_come_in_any_order(tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("q_r1,note,t,q_r0\n5,7,0,1\n6,7,1,2\n")
    ref = read_reference_file(str(p))
    np.testing.assert_array_equal(ref.q, [[1, 5], [2, 6]])
    np.testing.assert_array_equal(ref.t, [0, 1])


# ----------------------------------------------------------------- the config


def test_a_relative_path_is_taken_from_the_toml_file_and_from_the_cwd_in_set(tmp_path,
                                                                            monkeypatch):
    t, q = paper_samples(4, 0.5)
    (tmp_path / "refs").mkdir()
    write_csv(tmp_path / "refs" / "wave.csv", t, q)
    (tmp_path / "sc").mkdir()
    (tmp_path / "sc" / "s.toml").write_text(
        '[scenario]\nextend = "ideal"\n[sim]\nT = 4.0\n[channel]\ndelay = 0.5\n'
        '[reference]\nkind = "file"\nfile = "../refs/wave.csv"\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    cfg = load_scenario(str(tmp_path / "sc" / "s.toml")).config
    assert cfg.reference.file == str(tmp_path / "refs" / "wave.csv")
    # a TOML extending that one from another folder keeps the path of the file that named it
    (tmp_path / "child.toml").write_text('[scenario]\nextend = "sc/s.toml"\n')
    assert load_scenario(str(tmp_path / "child.toml")).config.reference.file == cfg.reference.file
    # --set is relative to the current directory: ../refs/wave.csv from elsewhere/ is the same
    over = load_scenario("ideal", {"sim.T": 4.0, "channel.delay": 0.5, "reference.kind": "file",
                                   "reference.file": "../refs/wave.csv"}).config
    assert over.reference.file == cfg.reference.file
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match="cannot read it"):
        load_scenario("ideal", {"sim.T": 4.0, "channel.delay": 0.5, "reference.kind": "file",
                                "reference.file": "../refs/wave.csv"})


def test_a_file_with_the_wrong_joint_count_is_refused_against_the_arm(tmp_path):
    p = write_csv(tmp_path / "r.csv", [0.0, 1.0], [[0.0] * 3, [1.0] * 3])
    with pytest.raises(ConfigError, match=r"commands 3 joints .*sim\.q0 has 2"):
        load_scenario("ideal", {"reference.kind": "file", "reference.file": str(p)})
    # the same file fits the three-link arm
    cfg = load_scenario("arm3_ideal", {"reference.kind": "file", "reference.file": str(p)}).config
    assert cfg.reference.kind == "file"


def test_the_cache_key_changes_when_the_file_does(tmp_path):
    from telerecon.cache import remote_key

    p = write_csv(tmp_path / "r.csv", [0.0, 1.0], [[0.0, 0.0], [1.0, 1.0]])
    cfg = apply_overrides(load_scenario("ideal").config,
                          {"reference.kind": "file", "reference.file": str(p)})
    k1 = remote_key(cfg)
    write_csv(p, [0.0, 1.0], [[0.0, 0.0], [1.0, 2.0]])
    assert remote_key(cfg) != k1


def test_a_file_rewritten_with_the_same_size_and_time_stamp_is_read_again(tmp_path):
    """The loaded reference is keyed on the content, as the cache key is: a rewrite of the
    same size within the file system's time-stamp tick is not served as it was."""
    from telerecon.engine import Case, run_cases
    from telerecon.remote.reference import load_reference_file

    p = write_csv(tmp_path / "r.csv", [0.0, 1.0], [[0.0, 0.0], [1.0, 1.0]])
    st = os.stat(p)
    first = load_reference_file(str(p))
    write_csv(p, [0.0, 1.0], [[0.0, 0.0], [1.0, 2.0]])  # the same number of bytes
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert os.stat(p).st_size == st.st_size and os.stat(p).st_mtime_ns == st.st_mtime_ns
    again = load_reference_file(str(p))
    assert again is not first and again(np.array([1.0]))[0][0, 1] == 2.0
    # and a run after the rewrite follows the new file, as one with a fresh process would
    cfg = apply_overrides(load_scenario("ideal").config,
                          {"reference.kind": "file", "reference.file": str(p), "sim.T": 1.0,
                           "channel.delay": 0.1, "local.methods": ["twin"]})
    run = run_cases([Case("", {}, cfg)])[0]
    assert run.remote.q_ref[-1, 1] == again(np.array([run.remote.t[-1]]))[0][0, 1]


# ----------------------------------------------------------------- real runs


def telerecon(*args: str, cwd: Path | None = None):
    """``telerecon ARGS`` run in ``cwd``, in this process (conftest's ``run_cli``): the
    status, stdout and stderr a real process gives (the shell's own view of an exit
    status is tests/test_cli.py's)."""
    with contextlib.chdir(cwd) if cwd is not None else contextlib.nullcontext():
        return run_cli(*args)


SHORT = ["--set", "sim.T=2", "--set", "channel.delay=0.5"]


def test_run_with_a_file_sampled_from_the_paper_reference_follows_the_paper_run(tmp_path):
    """A 10 ms CSV of the paper's reference, interpolated, drives the arm where the formula does.

    Interpolating the sine at h = 10 ms errs by at most h^2/8 * 0.02 rad/s^2 = 2.5e-7 rad
    in q_r and h/2 * 0.02 = 1e-4 rad/s in qd_r; through the PD the arm's angle moves by
    about 1e-6 rad (1.1e-6 when written): we assert below 1e-5 rad, and every method's
    ISE within 1e-4 relative (5.9e-6 at most when written) of the formula's run.
    """
    from telerecon.remote.pipeline import RemotePipeline

    t, q = paper_samples(2.0, 0.01)
    p = write_csv(tmp_path / "paper.csv", t, q)
    file_run = telerecon("run", "ideal", "--headless", "--json", *SHORT, "--set",
                         "reference.kind=file", "--set", f"reference.file={p}")
    paper_run = telerecon("run", "ideal", "--headless", "--json", *SHORT)
    assert file_run.returncode == 0 and paper_run.returncode == 0, file_run.stderr
    got, want = (json.loads(r.stdout)["metrics"] for r in (file_run, paper_run))
    assert got.keys() == want.keys()
    methods = [k for k in want if "ise_q" in want[k]]
    assert len(methods) == 6
    for method in methods:
        m = got[method]
        assert m["diverged"] == want[method]["diverged"], method
        if want[method]["diverged"]:  # extrapolate2, at t = d, in both
            assert m["diverged_at"] == want[method]["diverged_at"]
            continue
        for key in ("ise_q", "ise_qd"):
            assert np.isfinite(m[key]), (method, key)
            assert abs(m[key] - want[method][key]) <= 1e-4 * abs(want[method][key]), \
                (method, key, m[key], want[method][key])
    # the arm itself: the true trajectories of the two references
    base = {"sim.T": 2.0, "channel.delay": 0.5}
    cfg_p = load_scenario("ideal", base).config
    cfg_f = load_scenario("ideal", {**base, "reference.kind": "file",
                                    "reference.file": str(p)}).config
    a, b = (RemotePipeline(c).step(2000) for c in (cfg_p, cfg_f))
    err = np.abs(a.q - b.q).max()
    assert 0 < err < 1e-5, err  # not identical (it is interpolated), and close


def test_the_file_reference_drives_the_arm_where_the_file_says(tmp_path):
    """A step-free ramp of joint 0 to 0.3 rad and joint 1 held at -0.2: the arm ends there."""
    from telerecon.remote.pipeline import RemotePipeline

    p = write_csv(tmp_path / "r.csv", [0.0, 1.0, 3.0], [[0.1, 0.1], [0.3, -0.2], [0.3, -0.2]])
    cfg = load_scenario("ideal", {"sim.T": 3.0, "channel.delay": 0.5, "sim.gravity": 0.0,
                                  "reference.kind": "file", "reference.file": str(p)}).config
    out = RemotePipeline(cfg).step(3000)
    np.testing.assert_allclose(out.q_ref[-1], [0.3, -0.2])
    np.testing.assert_allclose(out.q[-1], [0.3, -0.2], atol=2e-3)


def test_a_parquet_reference_from_a_toml_file_runs(tmp_path):
    t, q = paper_samples(2.0, 0.05)
    write_parquet(tmp_path / "wave.parquet", t, q)
    (tmp_path / "s.toml").write_text(
        '[scenario]\nextend = "ideal"\n[sim]\nT = 2.0\n[channel]\ndelay = 0.5\n'
        '[reference]\nkind = "file"\nfile = "wave.parquet"\n')
    r = telerecon("run", str(tmp_path / "s.toml"), "--headless", "--json", cwd=Path("/"))
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)["metrics"]["proposed"]
    assert np.isfinite(m["ise_q"]) and m["ise_q"] > 0


# ----------------------------------------------------------------- bad files


def _bad(tmp_path: Path, name: str, content: bytes | str | None) -> Path:
    p = tmp_path / name
    if content is None:
        return p
    if content == "DIR":
        p.mkdir()
        return p
    if content == "FIFO":  # opening it would block: refused on what stat says
        os.mkfifo(p)
        return p
    if content == "PARQUET":  # a column name with a newline, echoed on one line
        write_parquet(p, [0.0, 1.0], [0.0, 1.0])
        import pyarrow.parquet as pq

        table = pq.read_table(p).rename_columns(["a\nb", "q_r0"])
        pq.write_table(table, p)
        return p
    if isinstance(content, str):
        content = content.encode()
    p.write_bytes(content)
    return p


BAD = [
    ("missing.csv", None, "cannot read it: No such file"),
    ("a_dir", "DIR", "it is a directory"),
    ("fifo.csv", "FIFO", "it is not a regular file"),
    ("newline.parquet", "PARQUET", r"no column 't' (columns: 'a\nb', 'q_r0')"),
    ("empty.csv", "", "it is empty"),
    ("no_t.csv", "time,q_r0,q_r1\n0,0,0\n1,1,1\n", "no column 't'"),
    ("no_joint.csv", "t,a,b\n0,0,0\n1,1,1\n", "no joint column q_r0"),
    ("gap.csv", "t,q_r0,q_r2\n0,0,0\n1,1,1\n", "no q_r1"),
    ("decreasing.csv", "t,q_r0,q_r1\n0,0,0\n2,1,1\n1,1,1\n",
     "strictly increasing: row 3 has t = 1.0 after 2.0"),
    ("repeated.csv", "t,q_r0,q_r1\n0,0,0\n0,1,1\n", "strictly increasing"),
    ("nan.csv", "t,q_r0,q_r1\n0,0,0\n1,nan,1\n", "'q_r0' holds nan in row 2"),
    ("inf.csv", "t,q_r0,q_r1\n0,0,0\ninf,1,1\n", "'t' holds inf in row 2"),
    ("text.csv", "t,q_r0,q_r1\n0,0,0\n1,one,1\n", "not a CSV of numbers"),
    ("short_row.csv", "t,q_r0,q_r1\n0,0,0\n1,1\n", "not a CSV of numbers"),
    ("header_only.csv", "t,q_r0,q_r1\n", "no rows"),
    ("twice.csv", "t,q_r0,q_r0\n0,0,0\n", "names a column twice"),
    ("binary.csv", b"\xff\xfe\x00garbage", "not a CSV or Parquet file"),
    ("broken.parquet", b"PAR1 this is not really parquet", "not a readable Parquet file"),
    ("three.csv", "t,q_r0,q_r1,q_r2\n0,0,0,0\n1,1,1,1\n", "commands 3 joints"),
]


@pytest.mark.parametrize(("name", "content", "needle"), BAD, ids=[b[0] for b in BAD])
def test_a_bad_reference_file_is_one_config_error(tmp_path, name, content, needle):
    p = _bad(tmp_path, name, content)
    with pytest.raises(ConfigError, match="reference.file") as e:
        load_scenario("ideal", {"sim.T": 2.0, "channel.delay": 0.5, "reference.kind": "file",
                                "reference.file": str(p)})
    msg = str(e.value)
    assert needle in msg and "\n" not in msg, msg


def test_a_parquet_column_of_text_or_with_nulls_is_refused(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"t": [0.0, 1.0], "q_r0": ["a", "b"], "q_r1": [0.0, 1.0]}),
                   tmp_path / "text.parquet")
    pq.write_table(pa.table({"t": [0.0, 1.0], "q_r0": [0.0, None], "q_r1": [0.0, 1.0]}),
                   tmp_path / "null.parquet")
    for name, needle in (("text.parquet", "'q_r0' is string, not numbers"),
                         ("null.parquet", "'q_r0' has 1 missing values")):
        with pytest.raises(ConfigError, match=needle):
            load_scenario("ideal", {"reference.kind": "file",
                                    "reference.file": str(tmp_path / name)})


def test_kind_file_without_a_file_is_an_error():
    with pytest.raises(ConfigError, match="reference.kind = 'file' needs reference.file"):
        load_scenario("ideal", {"reference.kind": "file"})


@pytest.mark.parametrize("case", ["missing", "nan", "none", "directory"])
def test_a_bad_file_is_one_line_and_exit_2(tmp_path, case):
    out = tmp_path / "out"
    out.mkdir()
    if case == "nan":
        (tmp_path / "r.csv").write_text("t,q_r0,q_r1\n0,0,0\n1,nan,1\n")
    if case == "directory":
        (tmp_path / "r.csv").mkdir()
    sets = [] if case == "none" else ["--set", f"reference.file={tmp_path / 'r.csv'}"]
    r = telerecon("run", "ideal", *SHORT, "--set", "reference.kind=file", *sets,
                  "--save", str(out / "x.rrd"), cwd=out)
    assert r.returncode == 2, r.stderr
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("telerecon: error: reference."), r.stderr
    assert "Traceback" not in r.stderr
    assert list(out.iterdir()) == []  # no recording left behind
