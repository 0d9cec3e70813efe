"""`pic speed --baseline REV`: the revision's tracer extracted as a second package, the
paired summary, and the errors a user can run into."""
import subprocess

import pytest

from app.errors import UsageError
from app.cli import main
from app.measure.speed_baseline import (BASELINE_PACKAGE, extract_baseline, paired_summary, repository_root,
                                resolve_revision)

ROOT = repository_root()
IN_GIT = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True).returncode == 0
needs_git = pytest.mark.skipif(not IN_GIT, reason="not a git checkout")


@needs_git
def test_the_revisions_tracer_is_extracted_once_as_its_own_package(tmp_path):
    sha = resolve_revision("HEAD")
    assert len(sha) == 40
    folder = extract_baseline(sha, tmp_path)
    pkg = folder / BASELINE_PACKAGE
    committed = subprocess.run(["git", "-C", str(ROOT), "show", f"{sha}:tracer/shading.py"],
                               capture_output=True, check=True).stdout
    assert (pkg / "shading.py").read_bytes() == committed
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "-r", "--name-only", sha, "tracer"],
                            capture_output=True, check=True, text=True).stdout.split()
    assert sorted(str(p.relative_to(folder)).replace(BASELINE_PACKAGE, "tracer", 1)
                  for p in pkg.rglob("*") if p.is_file()) == sorted(listed)
    stamp = (pkg / "__init__.py").stat().st_mtime_ns
    assert extract_baseline(sha, tmp_path) == folder  # reused, not written again
    assert (pkg / "__init__.py").stat().st_mtime_ns == stamp
    assert not list(folder.parent.glob("*.partial-*"))


@needs_git
def test_an_unknown_revision_is_a_one_line_error(tmp_path, capsys):
    with pytest.raises(UsageError, match="no such commit"):
        resolve_revision("no-such-branch-xyz")
    assert main(["speed", "--baseline", "no-such-branch-xyz", "--cache", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no-such-branch-xyz: no such commit" in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())  # nothing written


def test_outside_a_checkout_the_error_says_so(tmp_path):
    with pytest.raises(UsageError, match="not a git checkout"):
        resolve_revision("HEAD", root=tmp_path)


def test_compare_and_baseline_are_not_combined(capsys):
    assert main(["speed", "--compare", "mitsuba", "--baseline", "HEAD"]) == 2
    assert "give one of them" in capsys.readouterr().err


def test_paired_summary_is_the_median_of_per_pair_ratios():
    base = [1.0, 2.0, 1.0, 4.0, 1.0]
    new = [1.1, 2.0, 1.3, 4.4, 0.9]  # ratios 1.1, 1.0, 1.3, 1.1, 0.9
    med, q25, q75 = paired_summary(base, new)
    assert med == pytest.approx(1.1) and q25 == pytest.approx(1.0) and q75 == pytest.approx(1.1)
    # A drift that scales both trees of a pair alike leaves the ratios alone.
    drift = [0.5, 2.0, 1.5, 0.7, 1.0]
    assert paired_summary([b * d for b, d in zip(base, drift)], [n * d for n, d in zip(new, drift)]) == \
        pytest.approx((med, q25, q75))
    assert paired_summary([2.0], [3.0]) == (1.5, 1.5, 1.5)


@needs_git
def test_a_run_against_head_traces_both_trees(tmp_path, capsys):
    """End to end against this checkout's own last commit: the baseline package compiles its
    kernels (about a minute and a half, once per test session's cache) and both trees trace."""
    import json

    out = tmp_path / "rows.json"
    assert main(["speed", "--baseline", "HEAD", "--cache", str(tmp_path), "--res", "16x16", "--spp", "1",
                 "--pairs", "2", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "baseline" in text and "cornell" in text
    doc = json.loads(out.read_text())
    assert doc["written_by"] == "pic speed" and len(doc["baseline"]) == 40
    (row,) = doc["rows"]
    assert row["scene"] == "cornell" and row["estimator"] == "full" and row["pairs"] == 2
    for key in ("baseline_paths_per_s", "paths_per_s", "ratio", "ratio_q25", "ratio_q75"):
        assert row[key] > 0.0 and row[key] < float("inf")
