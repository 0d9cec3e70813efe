"""`pic observe --workers 2`: the jobs on a dask.distributed LocalCluster give exactly the files of
the in-process run (same seeds), and a failing task is retried.  No warning filter is needed:
neither the cluster's start nor its shutdown warns (pytest runs with filterwarnings = error)."""
import json

from app.cli import main

TINY = ["observe", "--scenes", "cornell-glossy", "--variants", "2", "--subjects", "2", "--spp", "2",
        "--res", "16x16", "--no-cache", "--quiet"]


def read_outputs(out):
    doc = json.loads((out / "observations.json").read_text())
    return (out / "ranks.csv").read_text(), (out / "indicators.csv").read_text(), doc


def test_local_cluster_matches_in_process(tmp_path):
    assert main(TINY + ["--out", str(tmp_path / "serial")]) == 0
    assert main(TINY + ["--out", str(tmp_path / "dask"), "--workers", "2"]) == 0
    ranks_s, ind_s, doc_s = read_outputs(tmp_path / "serial")
    ranks_d, ind_d, doc_d = read_outputs(tmp_path / "dask")
    assert ranks_d == ranks_s
    assert ind_d == ind_s
    assert doc_d == doc_s  # every FLIP, exposure and indicator, bit for bit
    marker = json.loads((tmp_path / "dask" / ".pic-output").read_text())
    assert marker["run"]["executor"].startswith("dask LocalCluster, 2 worker")
    assert marker["run"]["renders"] == 6 and marker["run"]["judgements"] == 4


def _flaky(marker: str) -> str:
    from pathlib import Path

    path = Path(marker)
    if not path.exists():
        path.write_text("failed once")
        raise RuntimeError("first try fails")
    return "second try"


def test_dask_executor_retries_a_failed_task(tmp_path):
    from app.observe.jobs import DaskExecutor

    ex = DaskExecutor(workers=1)
    try:
        future = ex.submit(_flaky, str(tmp_path / "tried"), key="flaky-test")
        assert [f.result() for f in ex.as_completed([future])] == ["second try"]
    finally:
        ex.close()
