"""A sweep's results directory opens in every Parquet dataset reader, and they agree.

The sweep has ok, diverged and failed cases: hgp diverges at theta = 3, and
channel.delay = -1 fails when the case is built, so its parts hold only nulls
in the metric columns; the ok parts hold only nulls in ``error``.
"""

import math

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from telerecon import sweeps as sw

COLS = ["case_id", "method", "seed", "channel.delay", "local.hgp_theta", "ise_q",
        "diverged", "diverged_at", "status", "error"]


@pytest.fixture(scope="module")
def results(cli, tmp_path_factory):
    out = tmp_path_factory.mktemp("readers") / "res.parquet"
    p = cli("sweep", "compare", "--grid", "channel.delay=0.5,-1", "--grid",
            "local.hgp_theta=0.3,3", "--seeds", "2", "--set", "sim.T=3", "--set",
            "disturbance.amplitude=0.02", "--set", "local.methods=proposed,hgp",
            "--out", str(out), "--workers", "1")
    assert p.returncode == 0, p.stderr
    return out


def _canon(records):
    """Rows as comparable tuples: NaN (pandas' null float) and None are the same null."""
    def cell(v):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return None
        if hasattr(v, "item"):  # numpy scalars
            v = v.item()
        return v

    return sorted(tuple(cell(r[c]) for c in COLS) for r in records)


def test_the_grid_has_ok_diverged_and_failed_rows(results):
    rows = sw.read_results(results).to_pylist()
    assert len(rows) == 2 * 2 * 2 * 2
    status = {r["status"] for r in rows}
    assert status == {"ok", "diverged", "failed"}
    failed = [r for r in rows if r["status"] == "failed"]
    # failed rows keep their seed and their swept values
    assert sorted({r["seed"] for r in failed}) == [0, 1]
    assert {r["channel.delay"] for r in failed} == {-1.0}
    assert {r["local.hgp_theta"] for r in failed} == {0.3, 3.0}
    assert all("channel.delay must be non-negative" in r["error"] for r in failed)


def test_every_part_has_the_one_schema(results):
    parts = sorted(results.glob("part-*.parquet"))
    assert len(parts) == 2 + 4  # one task per seed at d = 0.5, one per invalid case
    schemas = {pq.read_schema(f) for f in parts}
    assert len(schemas) == 1
    (schema,) = schemas
    # columns that are all null in some part keep their real type there
    assert schema.field("diverged_at").type == pa.float64()
    assert schema.field("error").type == pa.string()
    assert schema.field("ise_q").type == pa.float64()
    assert schema.field("tau_rel_rmse").type == pa.list_(pa.float64())
    assert schema.field("seed").type == pa.int64()
    assert schema.field("channel.delay").type == pa.float64()
    assert schema.field("diverged").type == pa.bool_()
    # the manifest is where dataset readers do not look
    names = sorted(f.name for f in results.iterdir())
    assert "_sweep.json" in names and "sweep.json" not in names
    assert all(n.startswith(("part-", "_")) for n in names)


def test_five_readers_agree(results):
    # imported here, not at collection: each pytest-xdist worker collects every module,
    # and these readers' imports took ~1 s of every worker's start
    import duckdb
    import pandas as pd
    import polars as pl
    import pyarrow.dataset as ds

    ref = _canon(sw.read_results(results).to_pylist())
    assert len(ref) == 16
    glob = str(results / "*.parquet")
    got = {
        "pandas": pd.read_parquet(results).to_dict("records"),
        "pyarrow.parquet": pq.read_table(results).to_pylist(),
        "pyarrow.dataset": ds.dataset(results).to_table().to_pylist(),
        "polars read": pl.read_parquet(glob).to_dicts(),
        "polars scan": pl.scan_parquet(glob).collect().to_dicts(),
    }
    con = duckdb.connect()
    cur = con.execute(f"SELECT * FROM read_parquet('{glob}')")
    names = [d[0] for d in cur.description]
    got["duckdb"] = [dict(zip(names, r, strict=True)) for r in cur.fetchall()]
    n = con.execute(f"SELECT count(*), count(DISTINCT case_id) FROM read_parquet('{glob}') "
                    "WHERE status = 'failed'").fetchone()
    assert n == (8, 4)
    for reader, records in got.items():
        assert _canon(records) == ref, reader
