"""Thurstone Case V scaling against a simulated Thurstonian observer with known scale values."""
import numpy as np
import pytest
from scipy import special

from metric import MetricInputError
from metric.scaling import (
    counts_from_rank_matrix,
    counts_from_rankings,
    read_matrix_csv,
    read_ranks_csv,
    scale,
    scale_report,
)

TRUE_SCALE = np.array([0.0, 0.3, 0.5, 0.8, 1.0, 1.1, 1.3, 1.5, 1.6])
ITEMS = [f"img{k}" for k in range(len(TRUE_SCALE))]


def thurstone_ranks(true_scale, subjects, rng):
    """(subjects, k) ranks (1 = lowest) from a Case V observer: q = S + N(0, 1/2) per image,
    so a pair difference has unit standard deviation, the scale's unit."""
    q = true_scale + rng.normal(0.0, np.sqrt(0.5), (subjects, len(true_scale)))
    return np.argsort(np.argsort(q, axis=1), axis=1) + 1.0


def z_error_bound(true_scale, subjects):
    """Four times a bound on the standard error of a recovered difference S_c - S_0.

    Each z_rc has se ~ sqrt(p (1 - p) / N) / phi(z) (delta method); a Torgerson
    value averages k of them, whose se cannot exceed the largest one, and a
    difference of two values at most doubles it.
    """
    d = true_scale[None, :] - true_scale[:, None]
    p = special.ndtr(d)
    se = np.sqrt(p * (1 - p) / subjects) / (np.exp(-0.5 * d**2) / np.sqrt(2 * np.pi))
    return 4 * 2 * se.max()


@pytest.mark.parametrize("method", ["torgerson", "ml"])
def test_recovers_known_scale_with_many_subjects(method):
    rng = np.random.default_rng(11)
    subjects = 3000
    counts = counts_from_rank_matrix("v1", ITEMS, thurstone_ranks(TRUE_SCALE, subjects, rng))
    result = scale(counts, method=method)
    assert np.corrcoef(result.values, TRUE_SCALE)[0, 1] > 0.99
    assert result.values.min() == 0.0
    # The unit is the Case V difference sd, so the values themselves are recovered.
    assert np.max(np.abs(result.values - TRUE_SCALE)) < z_error_bound(TRUE_SCALE, subjects)
    assert result.clipped_pairs == 0
    assert result.p_value is not None and 0.0 <= result.p_value <= 1.0
    assert result.rms_proportion_error < 0.02


def test_few_subjects_still_finite_and_rank_consistent():
    rng = np.random.default_rng(2)
    counts = counts_from_rank_matrix("v", ITEMS, thurstone_ranks(TRUE_SCALE * 3, 10, rng))
    for method in ("torgerson", "ml"):
        values = scale(counts, method=method).values
        assert np.all(np.isfinite(values))
        assert np.corrcoef(values, TRUE_SCALE)[0, 1] > 0.8


@pytest.mark.parametrize("method", ["torgerson", "ml"])
def test_unanimous_judgements_give_finite_ordered_values(method):
    subjects = 10
    ranks = np.tile(np.arange(1.0, 10.0), (subjects, 1))  # everyone agrees
    result = scale(counts_from_rank_matrix("v", ITEMS, ranks), method=method)
    assert np.all(np.isfinite(result.values))
    assert np.all(np.diff(result.values) > 0)
    if method == "torgerson":
        # Every pair clipped at 1/(2N): values equally spaced by 2 z / k.
        z = special.ndtri(1 - 1 / (2 * subjects))
        assert np.diff(result.values) == pytest.approx(np.full(8, 2 * z / 9))
        assert result.clipped_pairs == 36


def test_ties_and_partial_rankings():
    rankings = {"a": {"x": 1, "y": 1, "z": 2}, "b": {"x": 1, "z": 2}}
    counts = counts_from_rankings("s", rankings)
    i = {n: k for k, n in enumerate(counts.items)}
    assert counts.n[i["x"], i["y"]] == 1 and counts.wins[i["x"], i["y"]] == 0.5
    assert counts.n[i["x"], i["z"]] == 2 and counts.wins[i["x"], i["z"]] == 2
    assert counts.n[i["y"], i["z"]] == 1


def test_disconnected_design_is_an_error():
    rankings = {"a": {"x": 1, "y": 2}, "b": {"u": 1, "v": 2}}
    with pytest.raises(MetricInputError, match="never linked"):
        scale(counts_from_rankings("s", rankings))


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_read_ranks_csv_and_errors(tmp_path):
    rng = np.random.default_rng(5)
    ranks = thurstone_ranks(TRUE_SCALE, 40, rng)
    lines = ["subject,set,image,rank"]
    for s, row in enumerate(ranks):
        lines += [f"s{s},view1,{item},{int(r)}" for item, r in zip(ITEMS, row)]
    path = write(tmp_path, "ranks.csv", "\n".join(lines) + "\n")
    sets = read_ranks_csv(path)
    assert list(sets) == ["view1"] and sets["view1"].n.max() == 40
    report = scale_report({"view1": scale(sets["view1"])})
    assert set(report["sets"]["view1"]["scale"]) == set(ITEMS)

    bad = write(tmp_path, "dup.csv", "subject,set,image,rank\ns1,v,D,1\ns1,v,gold,2\ns1,v,D,3\n")
    with pytest.raises(MetricInputError, match=r"dup.csv: row 4: subject 's1' ranks image 'D' twice in set 'v'"):
        read_ranks_csv(bad)
    bad = write(tmp_path, "hdr.csv", "subject,set,picture,rank\n")
    with pytest.raises(MetricInputError, match=r"hdr.csv: row 1: header lacks column\(s\) image"):
        read_ranks_csv(bad)
    bad = write(tmp_path, "rank.csv", "subject,set,image,rank\ns1,v,D,first\n")
    with pytest.raises(MetricInputError, match=r"rank.csv: row 2: rank 'first' is not a number"):
        read_ranks_csv(bad)
    bad = write(tmp_path, "short.csv", "subject,set,image,rank\ns1,v,D\n")
    with pytest.raises(MetricInputError, match=r"short.csv: row 2: 3 fields"):
        read_ranks_csv(bad)
    with pytest.raises(MetricInputError, match="no such file"):
        read_ranks_csv(tmp_path / "none.csv")


def test_read_matrix_csv_and_errors(tmp_path):
    p = special.ndtr(TRUE_SCALE[None, :3] - TRUE_SCALE[:3, None])
    header = "," + ",".join(ITEMS[:3])
    rows = [f"{ITEMS[r]}," + ",".join(f"{v:.12f}" for v in p[r]) for r in range(3)]
    path = write(tmp_path, "pc.csv", "\n".join([header] + rows) + "\n")
    counts = read_matrix_csv(path)
    result = scale(counts)
    assert result.values == pytest.approx(TRUE_SCALE[:3], abs=1e-9)  # exact proportions: exact scale
    unlabelled = write(tmp_path, "pc2.csv", "a,b\n0.5,1\n0,0.5\n")
    with pytest.raises(MetricInputError, match="--judgements"):
        read_matrix_csv(unlabelled)
    finite = scale(read_matrix_csv(unlabelled, judgements=10)).values
    assert np.all(np.isfinite(finite)) and finite[1] > 0
    bad = write(tmp_path, "pc3.csv", ",a,b\na,0.5,0.7\nc,0.3,0.5\n")
    with pytest.raises(MetricInputError, match=r"pc3.csv: row 3: unknown item 'c'"):
        read_matrix_csv(bad)
    bad = write(tmp_path, "pc4.csv", "a,b\n0.5,0.7\n0.4,0.5\n")
    with pytest.raises(MetricInputError, match=r"pc4.csv: row 2: column 'b'.*sum to 1"):
        read_matrix_csv(bad)
    bad = write(tmp_path, "pc5.csv", "a,b\n0.5,x\n0.4,0.5\n")
    with pytest.raises(MetricInputError, match=r"pc5.csv: row 2: column 'b': 'x' is not a number"):
        read_matrix_csv(bad)
