"""Thurstonian scaling, Case V (paper section 4.3), from rank orders or paired comparisons.

Judgements become pair counts: ``wins[r, c]`` = number of judgements preferring
item c over item r, ``n[r, c]`` = number of judgements of the pair.  A
subject's rank order of k images gives one judgement for each of its k(k-1)/2
pairs (rank 1 = lowest quality; a tie counts half to each side).

Case V (equal, uncorrelated discriminal dispersions) models
``P(c preferred over r) = Phi(S_c - S_r)``: the scale unit is the standard
deviation of the difference of two discriminal processes.

Two estimators:

* ``torgerson`` (default): ``z_rc = Phi^-1(p_rc)`` and the least-squares
  solution of ``S_c - S_r = z_rc`` over every compared pair (for a complete
  design this is Torgerson's column means of the z matrix).  Unanimous pairs
  (p = 0 or 1) would give infinite z; proportions are clipped to
  ``[1/(2n), 1 - 1/(2n)]`` first, the usual half-a-judgement correction, so the
  scale stays finite and ordered.
* ``ml``: maximum likelihood of the binomial pair counts under Case V with a
  weak Gaussian prior ``S ~ N(0, PRIOR_SD^2)`` on each value, which keeps the
  optimum finite when some item wins every comparison.

Scale values are shifted so the lowest is 0.  Goodness of fit: the RMS
difference between observed and fitted proportions and Mosteller's chi-square
on arcsine-transformed proportions, ``sum 4 n (asin sqrt p - asin sqrt p_hat)^2``
with ``pairs - (k - 1)`` degrees of freedom.  Pairs from one subject's ranking
are not independent (a ranking is transitive), so its p-value is indicative.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import optimize, special, stats

from .errors import MetricInputError, MetricWarning
from .files import read_csv_rows

METHODS = ("torgerson", "ml")
PRIOR_SD = 10.0  # in scale units; typical image sets span 0-3, so the prior barely pulls
RANK_COLUMNS = ("subject", "set", "image", "rank")
# Scale values closer than this (scale units) count as equal.
EQUAL_SCALE_ATOL = 1e-12


@dataclass
class PairCounts:
    """Pair judgements of one image set: items (k,), wins (k, k), n (k, k) float64."""

    name: str
    items: list[str]
    wins: np.ndarray
    n: np.ndarray
    source: str = ""
    rows: dict[str, int] = field(default_factory=dict)  # item -> first CSV row naming it
    # False for a proportion matrix read without --judgements: n is then a
    # placeholder of 1, nothing is clipped and no chi-square is reported.
    judgements_known: bool = True

    @property
    def proportions(self) -> np.ndarray:
        """p[r, c] = share of judgements preferring c over r (0.5 where the pair was never judged)."""
        return np.divide(self.wins, self.n, out=np.full_like(self.wins, 0.5), where=self.n > 0)


@dataclass
class ScaleResult:
    name: str
    items: list[str]
    values: np.ndarray  # (k,), lowest 0
    method: str
    rms_proportion_error: float
    chi2: float | None
    dof: int
    p_value: float | None
    clipped_pairs: int

    def as_dict(self) -> dict:
        return {
            "scale": {item: float(v) for item, v in zip(self.items, self.values)},
            "fit": {
                "method": self.method,
                "rms_proportion_error": self.rms_proportion_error,
                "mosteller_chi2": self.chi2,
                "dof": self.dof,
                "p_value": self.p_value,
                "clipped_pairs": self.clipped_pairs,
            },
        }


def counts_from_rankings(name: str, rankings: dict[str, dict[str, float]], *, source: str = "",
                         rows: dict | None = None) -> PairCounts:
    """Pair counts of one set from ``subject -> {image: rank}`` (rank 1 = lowest quality).

    A subject who ranked only some images contributes the pairs among those.
    """
    items = sorted({item for ranks in rankings.values() for item in ranks})
    index = {item: i for i, item in enumerate(items)}
    ranks = np.full((len(rankings), len(items)), np.nan)
    for s, by_image in enumerate(rankings.values()):
        for item, rank in by_image.items():
            ranks[s, index[item]] = rank
    return counts_from_rank_matrix(name, items, ranks, source=source, rows=rows)


def counts_from_rank_matrix(name: str, items: list[str], ranks: np.ndarray, *, source: str = "",
                            rows: dict | None = None) -> PairCounts:
    """Pair counts from a (subjects, items) rank array, NaN where a subject did not rank an item."""
    ranks = np.asarray(ranks, dtype=np.float64)
    valid = ~np.isnan(ranks)
    both = valid[:, :, None] & valid[:, None, :]
    row_rank, col_rank = ranks[:, :, None], ranks[:, None, :]
    with np.errstate(invalid="ignore"):
        better = np.where(both, (col_rank > row_rank) + 0.5 * (col_rank == row_rank), 0.0)
    n = both.sum(axis=0).astype(np.float64)
    wins = better.sum(axis=0)
    np.fill_diagonal(n, 0.0)
    np.fill_diagonal(wins, 0.0)
    return PairCounts(name, list(items), wins, n, source, dict(rows or {}))


def read_ranks_csv(path) -> dict[str, PairCounts]:
    """Read ``subject,set,image,rank`` rows; returns set -> pair counts (sets in file order)."""
    path = Path(path)
    rankings: dict[str, dict[str, dict[str, float]]] = {}
    first_row: dict[str, dict[str, int]] = {}
    seen: dict[tuple, int] = {}
    rows = read_csv_rows(path)
    if not rows:
        raise MetricInputError(f"{path}: row 1: empty file (expected header {','.join(RANK_COLUMNS)})")
    header = [h.strip().lower() for h in rows[0]]
    missing = [c for c in RANK_COLUMNS if c not in header]
    if missing:
        raise MetricInputError(f"{path}: row 1: header lacks column(s) {', '.join(missing)} "
                               f"(expected {','.join(RANK_COLUMNS)})")
    col = {c: header.index(c) for c in RANK_COLUMNS}
    for row_no, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            raise MetricInputError(f"{path}: row {row_no}: {len(row)} fields, header has {len(header)}")
        subject, set_name, image, rank_text = (row[col[c]].strip() for c in RANK_COLUMNS)
        for label, value in (("subject", subject), ("set", set_name), ("image", image)):
            if not value:
                raise MetricInputError(f"{path}: row {row_no}: empty {label}")
        try:
            rank = float(rank_text)
        except ValueError:
            raise MetricInputError(f"{path}: row {row_no}: rank {rank_text!r} is not a number") from None
        if not np.isfinite(rank) or rank < 1:
            raise MetricInputError(f"{path}: row {row_no}: rank {rank_text!r} must be a number >= 1")
        key = (subject, set_name, image)
        if key in seen:
            raise MetricInputError(f"{path}: row {row_no}: subject {subject!r} ranks image {image!r} "
                                   f"twice in set {set_name!r} (first at row {seen[key]})")
        seen[key] = row_no
        rankings.setdefault(set_name, {}).setdefault(subject, {})[image] = rank
        first_row.setdefault(set_name, {}).setdefault(image, row_no)
    if not rankings:
        raise MetricInputError(f"{path}: row 2: no rankings")
    result = {}
    for set_name, by_subject in rankings.items():
        counts = counts_from_rankings(set_name, by_subject, source=str(path), rows=first_row[set_name])
        if len(counts.items) < 2:
            raise MetricInputError(f"{path}: row {first_row[set_name][counts.items[0]]}: set {set_name!r} "
                                   "has fewer than 2 images")
        result[set_name] = counts
    return result


def read_matrix_csv(path, *, judgements: int | None = None, name: str | None = None) -> PairCounts:
    """Read a paired-comparison proportion matrix.

    Row 1 names the items; entry [row, col] is the proportion of judgements
    preferring the column item over the row item.  A leading label column is
    allowed (it must repeat the header's names in order).  ``judgements`` is the
    number of judgements per pair; without it proportions of exactly 0 or 1
    cannot be made finite and are refused.
    """
    path = Path(path)
    rows = [r for r in read_csv_rows(path) if any(c.strip() for c in r)]
    if not rows:
        raise MetricInputError(f"{path}: row 1: empty file")
    header = [h.strip() for h in rows[0]]
    labelled = header[0] == "" or (len(rows) > 1 and not _is_number(rows[1][0]))
    items = header[1:] if labelled else header
    if len(items) < 2:
        raise MetricInputError(f"{path}: row 1: need at least 2 item names")
    if len(set(items)) != len(items):
        dup = next(i for i in items if items.count(i) > 1)
        raise MetricInputError(f"{path}: row 1: item {dup!r} named twice")
    if len(rows) - 1 != len(items):
        raise MetricInputError(f"{path}: row {len(rows)}: {len(rows) - 1} matrix rows for {len(items)} items")
    k = len(items)
    p = np.zeros((k, k))
    for r, row in enumerate(rows[1:]):
        row_no = r + 2
        cells = [c.strip() for c in row]
        if labelled:
            if cells[0] != items[r]:
                raise MetricInputError(f"{path}: row {row_no}: unknown item {cells[0]!r} "
                                       f"(expected {items[r]!r}, the header's item {r + 1})")
            cells = cells[1:]
        if len(cells) != k:
            raise MetricInputError(f"{path}: row {row_no}: {len(cells)} values for {k} items")
        for c, cell in enumerate(cells):
            if r == c and cell in ("", "-"):
                p[r, c] = 0.5
                continue
            if not _is_number(cell):
                raise MetricInputError(f"{path}: row {row_no}: column {items[c]!r}: {cell!r} is not a number")
            value = float(cell)
            if not 0.0 <= value <= 1.0:
                raise MetricInputError(f"{path}: row {row_no}: column {items[c]!r}: proportion {value} "
                                       "outside [0, 1]")
            p[r, c] = value
    for r in range(k):
        for c in range(r + 1, k):
            if abs(p[r, c] + p[c, r] - 1.0) > 1e-6:
                raise MetricInputError(f"{path}: row {r + 2}: column {items[c]!r}: p = {p[r, c]} but the "
                                       f"mirrored entry is {p[c, r]}; they must sum to 1")
    extreme = np.any((p == 0) | (p == 1))
    if judgements is None:
        if extreme:
            raise MetricInputError(f"{path}: proportions of 0 or 1 need the number of judgements per pair "
                                   "(--judgements N) to be made finite")
        n_value = 1.0
    else:
        if judgements < 1:
            raise MetricInputError(f"{path}: judgements must be >= 1, got {judgements}")
        n_value = float(judgements)
    n = np.full((k, k), n_value)
    np.fill_diagonal(n, 0.0)
    wins = p * n
    return PairCounts(name or path.stem, list(items), wins, n, str(path), {i: 1 for i in items},
                      judgements is not None)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _pairs(counts: PairCounts) -> tuple[np.ndarray, np.ndarray]:
    r, c = np.nonzero(np.triu(counts.n > 0, 1))
    return r, c


def _check_connected(counts: PairCounts, r, c, where: str) -> None:
    k = len(counts.items)
    parent = list(range(k))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in zip(r, c):
        parent[find(a)] = find(b)
    groups = {find(a) for a in range(k)}
    if len(groups) > 1:
        lonely = [counts.items[a] for a in range(k) if find(a) != find(0)]
        raise MetricInputError(f"{where}: set {counts.name!r}: items {counts.items[0]!r} and {lonely[0]!r} are "
                               "never linked by comparisons, so no common scale exists")


def _torgerson(counts: PairCounts, r, c) -> tuple[np.ndarray, int]:
    k = len(counts.items)
    n = counts.n[r, c]
    half = 0.5 / n if counts.judgements_known else np.zeros_like(n)
    p = counts.wins[r, c] / n
    clipped = int(np.sum((p < half) | (p > 1 - half)))
    z = special.ndtri(np.clip(p, half, 1 - half))
    design = np.zeros((len(r) + 1, k))
    design[np.arange(len(r)), c] = 1.0
    design[np.arange(len(r)), r] = -1.0
    design[-1] = 1.0  # fixes the free additive constant (sum S = 0)
    values = np.linalg.lstsq(design, np.append(z, 0.0), rcond=None)[0]
    return values, clipped


def _maximum_likelihood(counts: PairCounts, r, c) -> np.ndarray:
    win_c = counts.wins[r, c]  # c preferred over r
    win_r = counts.wins[c, r]
    precision = 1.0 / PRIOR_SD**2

    def objective(s):
        d = s[c] - s[r]
        log_p, log_q = special.log_ndtr(d), special.log_ndtr(-d)
        value = -(win_c @ log_p + win_r @ log_q) + 0.5 * precision * (s @ s)
        log_pdf = -0.5 * d * d - 0.5 * np.log(2 * np.pi)
        # d/dd [w log Phi(d)] = w phi(d) / Phi(d), evaluated in logs to stay finite in the tails.
        g_d = -(win_c * np.exp(log_pdf - log_p) - win_r * np.exp(log_pdf - log_q))
        grad = precision * s
        np.add.at(grad, c, g_d)
        np.add.at(grad, r, -g_d)
        return value, grad

    start, _ = _torgerson(counts, r, c)
    result = optimize.minimize(objective, start, jac=True, method="L-BFGS-B",
                               options={"maxiter": 2000, "gtol": 1e-10, "ftol": 1e-14})
    return result.x


def scale(counts: PairCounts, *, method: str = "torgerson") -> ScaleResult:
    """Case V interval scale of one image set (lowest value 0) with its goodness of fit."""
    if method not in METHODS:
        raise MetricInputError(f"scaling method: {method!r} is not one of {', '.join(METHODS)}")
    where = counts.source or counts.name
    r, c = _pairs(counts)
    if len(r) == 0:
        raise MetricInputError(f"{where}: set {counts.name!r}: no item pair was judged")
    _check_connected(counts, r, c, where)
    n = counts.n[r, c]
    if counts.judgements_known and np.all(n < 2):
        raise MetricInputError(
            f"{where}: set {counts.name!r}: every pair was judged only once (a single subject's ranking); "
            "one judgement per pair gives no interval scale (its proportion 0 or 1 is clipped to "
            "1/(2n) = 0.5, so every value would be 0): need at least 2 judgements per pair")
    single = int(np.sum(n < 2)) if counts.judgements_known else 0
    if single and method == "torgerson":
        warnings.warn(f"{where}: set {counts.name!r}: {single} of {len(r)} pairs were judged only once; their "
                      "proportions are clipped to 0.5 and pull those values together (--method ml uses them)",
                      MetricWarning, stacklevel=2)
    values, clipped = _torgerson(counts, r, c)
    if method == "ml":
        values = _maximum_likelihood(counts, r, c)
    values = values - values.min()
    if np.all(np.abs(values) <= EQUAL_SCALE_ATOL):
        warnings.warn(f"{where}: set {counts.name!r}: every scale value is 0 (the judgements show no "
                      "preference between any two images)", MetricWarning, stacklevel=2)
    p_obs = counts.wins[r, c] / n
    p_fit = special.ndtr(values[c] - values[r])
    rms = float(np.sqrt(np.mean((p_obs - p_fit) ** 2)))
    dof = int(len(r) - (len(counts.items) - 1))
    chi2, p_value = None, None
    if counts.judgements_known:
        chi2 = float(np.sum(4.0 * n * (np.arcsin(np.sqrt(p_obs)) - np.arcsin(np.sqrt(p_fit))) ** 2))
        p_value = float(stats.chi2.sf(chi2, dof)) if dof > 0 else None
    return ScaleResult(counts.name, list(counts.items), values, method, rms, chi2, dof, p_value, clipped)


def scale_all(sets: dict[str, PairCounts], *, method: str = "torgerson") -> dict[str, ScaleResult]:
    return {name: scale(counts, method=method) for name, counts in sets.items()}


def scale_report(results: dict[str, ScaleResult]) -> dict:
    """The JSON document ``pic scale`` writes and ``pic calibrate`` reads."""
    method = next(iter(results.values())).method if results else "torgerson"
    return {
        "method": method,
        "unit": "standard deviation of a Case V difference (Phi(S_c - S_r) = P(c over r))",
        "sets": {name: res.as_dict() for name, res in results.items()},
    }
