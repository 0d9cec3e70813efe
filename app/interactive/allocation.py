"""Sample allocation across components by water-filling (docs/design.md, section 5, "Allocation").

The engine traces *shared* camera paths: every path gives a D sample (next-event
estimation and the BSDF-sampled ray at the visible point), and a path that arrives at its
first indirect vertex with class j (ID, IG, IS) continues with probability q_j; a path
that turns hybrid continues with probability q_H.  So a frame buys

    n      new camera paths (each one D sample)               at t_D seconds each,
    m_j    new samples of indirect component j, 0 <= m_j <= r_j n, at t_j seconds each,

where r_j is the fraction of paths that reach component j's first vertex (the share of
lobe j in the visible materials' lobe selection) and q_j = m_j / (r_j n).

Quality model (eq 14 with a convergence measure): c_j(N) = 1 - (k_j / sqrt(N + 1))^p after N
samples in total (one pseudo-sample keeps c finite at N = 0; p = 1 is the paper's linear form,
p = 2 the displayed variance, which the session uses), so the frame maximises

    G(n, m) = a_D c_D(M_D + n) + sum_j a_j c_j(M_j + m_j)
    subject to   n t_D + sum_j m_j t_j <= T,   0 <= m_j <= r_j n,

with M the samples already taken.  G is concave and the constraints linear, so the
optimum is the KKT point, found exactly (to floating-point tolerance) by water-filling:
for a price lambda per second each component takes the samples whose marginal gain
(p / 2) a_j k_j^p / (M_j + m_j + 1)^(p / 2 + 1) exceeds lambda t_j; the caps m_j <= r_j n couple the
indirect components to the number of paths, so for each lambda the best n is found on
the concave profile phi(n) (the root of its derivative), and lambda where the spend meets
the budget (both by Brent's method).  Components with a_j = 0, k_j = 0 or r_j = 0 get no samples (m_j = 0, q_j = 0);
budget that no component can use goes to more paths (D is always rendered).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from scipy.optimize import brentq

INDIRECT = ("ID", "IG", "IS", "H")
MIN_COST = 1e-12  # seconds; a zero measured cost is treated as this
_ITER = 100  # iterations of each root search at most (Brent's method needs far fewer)


@dataclass
class ComponentModel:
    """What the allocator knows of one component."""

    weight: float  # a_j (importance; a_D for D)
    noise: float  # k_j in c_j(N) = 1 - k_j / sqrt(N + 1)
    cost: float  # t_j seconds per sample (D: per camera path)
    samples: float = 0.0  # M_j, samples so far
    rate: float = 1.0  # r_j, samples of j available per camera path (D: 1)
    power: float = 1.0  # p in c_j(N) = 1 - (k_j / sqrt(N + 1))^p: 1 noise, 2 variance
    dedicated_cost: float | None = None  # t'_j per sample of a dedicated estimator (no cap); None: none
    bonus: float = 0.0  # gain per sample from what each sample also feeds (a shared ID path that
    #                    later turns hybrid is an H sample too), linearised at the current state


@dataclass
class Allocation:
    """One frame's plan: n paths, m_j samples and the survival probabilities q_j = m_j/(r_j n)."""

    paths: float
    samples: dict[str, float] = field(default_factory=dict)  # m_j for each indirect component (all sources)
    dedicated: dict[str, float] = field(default_factory=dict)  # of which from dedicated estimators
    keep: dict[str, float] = field(default_factory=dict)  # q_j in [0, 1] (shared paths)
    seconds: dict[str, float] = field(default_factory=dict)  # planned seconds per component (D: paths)
    gain: float = 0.0  # G(n, m) - G(0, 0)

    def shares(self, by: str = "seconds") -> dict[str, float]:
        """Fractions of the frame's planned seconds (or samples) per component, D included."""
        if by == "seconds":
            vals = dict(self.seconds)
        else:
            vals = {"D": self.paths, **self.samples}
        total = sum(max(v, 0.0) for v in vals.values())
        return {k: (max(v, 0.0) / total if total > 0 else 0.0) for k, v in vals.items()}


def _value(c: ComponentModel, extra: float) -> float:
    return -c.weight * c.noise ** c.power / (c.samples + extra + 1.0) ** (0.5 * c.power) + c.bonus * extra


def _marginal(c: ComponentModel, extra: float) -> float:
    h = 0.5 * c.power
    return h * c.weight * c.noise ** c.power / (c.samples + extra + 1.0) ** (h + 1.0) + c.bonus


def _unconstrained(c: ComponentModel, lam: float, *, dedicated: bool = False) -> float:
    """Samples of ``c`` whose marginal gain per second exceeds ``lam`` (no cap); ``dedicated``:
    bought from its dedicated estimator (its cost, no bonus)."""
    h = 0.5 * c.power
    wk = c.weight * c.noise ** c.power
    cost = max(c.dedicated_cost, MIN_COST) if dedicated else c.cost
    bonus = 0.0 if dedicated else c.bonus
    if (wk <= 0.0 and bonus <= 0.0) or c.rate <= 0.0 and c.dedicated_cost is None:
        return 0.0
    price = lam * max(cost, MIN_COST) - bonus
    if price <= 0.0:
        return math.inf
    if wk <= 0.0:
        return 0.0
    return max(0.0, (h * wk / price) ** (1.0 / (h + 1.0)) - c.samples - 1.0)


def _split(c: ComponentModel, lam: float, cap: float) -> tuple[float, float, bool]:
    """(shared, dedicated, capped) samples of ``c`` at price ``lam`` with shared samples <= cap."""
    u_s = _unconstrained(c, lam)
    if u_s <= cap:
        return u_s, 0.0, False
    ded = 0.0
    if c.dedicated_cost is not None:
        ded = max(0.0, _unconstrained(c, lam, dedicated=True) - cap)
    return cap, ded, True


def _plan_for_price(d: ComponentModel, ind: dict[str, ComponentModel], lam: float, n_max: float):
    """Best (n, shared, dedicated) for price ``lam`` per second, n <= n_max."""
    t_d = max(d.cost, MIN_COST)

    def dphi(n: float) -> float:
        g = _marginal(d, n) - lam * t_d
        for c in ind.values():
            if c.rate > 0.0:
                shared, ded, capped = _split(c, lam, c.rate * n)
                if capped:
                    g += c.rate * (_marginal(c, shared + ded) - lam * max(c.cost, MIN_COST))
        return g

    if dphi(0.0) <= 0.0:
        n = 0.0
    elif dphi(n_max) >= 0.0:
        n = n_max
    else:
        # dphi is continuous and decreasing in n (phi is concave): Brent's method finds its
        # root in a fraction of the evaluations bisection needs for the same tolerance.
        n = brentq(dphi, 0.0, n_max, xtol=1e-11, rtol=1e-11, maxiter=_ITER)
    shared, ded = {}, {}
    for j, c in ind.items():
        shared[j], ded[j], _ = _split(c, lam, c.rate * n) if c.rate > 0.0 else (0.0, 0.0, False)
        if c.rate <= 0.0 and c.dedicated_cost is not None:
            ded[j] = _unconstrained(c, lam, dedicated=True)  # no shared paths: all dedicated
    return n, shared, ded


def _cost(d: ComponentModel, ind: dict[str, ComponentModel], n: float, shared: dict, ded: dict) -> float:
    total = n * max(d.cost, MIN_COST)
    for j, c in ind.items():
        total += shared[j] * max(c.cost, MIN_COST)
        if ded.get(j, 0.0) > 0.0:
            total += ded[j] * max(c.dedicated_cost, MIN_COST)
    return total


def allocate(d: ComponentModel, indirect: dict[str, ComponentModel], budget: float) -> Allocation:
    """Water-filling: the (n, m_j) that maximise predicted quality within ``budget`` seconds."""
    ind = {j: c for j, c in indirect.items()}
    for name, c in (("D", d), *ind.items()):
        if not (isinstance(c.power, (int, float)) and math.isfinite(c.power) and c.power > 0.0):
            raise ValueError(f"allocation: {name}.power must be positive, got {c.power!r}")
        for attr in ("weight", "noise", "cost", "samples", "rate", "bonus"):
            v = getattr(c, attr)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"allocation: {name}.{attr} must be finite and >= 0, got {v!r}")
        v = c.dedicated_cost
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
            raise ValueError(f"allocation: {name}.dedicated_cost must be finite and >= 0, got {v!r}")
    if not (math.isfinite(budget) and budget >= 0.0):
        raise ValueError(f"allocation: budget must be finite and >= 0, got {budget!r}")
    t_d = max(d.cost, MIN_COST)
    n_max = budget / t_d
    zero = {j: 0.0 for j in ind}
    if budget == 0.0:
        return _finish(d, ind, 0.0, zero, zero)

    def reachable(c):
        return c.rate > 0.0 or c.dedicated_cost is not None

    useful = (d.weight * d.noise > 0.0) or any((c.weight * c.noise > 0.0 or c.bonus > 0.0) and reachable(c)
                                                  for c in ind.values())
    if not useful:  # nothing to gain anywhere: D is always rendered, so spend it on paths
        return _finish(d, ind, n_max, zero, zero)
    # Bracket the price: at lam_hi nothing is worth buying; at lam_lo the budget is exceeded
    # (or everything is capped and the rest goes to paths, handled below).
    cheapest = [max(min(c.cost, c.dedicated_cost if c.dedicated_cost is not None else math.inf), MIN_COST)
                for c in ind.values()]
    lam_hi = max([_marginal(d, 0.0) / t_d] + [_marginal(c, 0.0) / t for c, t in zip(ind.values(), cheapest)])
    lam_hi = max(lam_hi, 1e-300) * 2.0
    lam_lo = lam_hi
    for _ in range(200):
        lam_lo *= 1e-3
        plan = _plan_for_price(d, ind, lam_lo, n_max)
        if _cost(d, ind, *plan) >= budget or lam_lo < 1e-300:
            break
    plan = _plan_for_price(d, ind, lam_lo, n_max)
    if _cost(d, ind, *plan) < budget:
        # Even at a vanishing price the useful purchases do not fill the budget: every
        # component is capped by the paths, so the rest buys more paths (D + capped j).
        return _fill_with_paths(d, ind, budget, plan[1], plan[2])
    # The price: the spend is continuous and non-increasing in lambda, so Brent's method on
    # log(lambda) between the bracket's ends finds where it meets the budget; the plan is then
    # taken on the feasible side of that root (within the budget).
    x_lo, x_hi = math.log(max(lam_lo, 1e-300)), math.log(lam_hi)

    def excess(x: float) -> float:
        return _cost(d, ind, *_plan_for_price(d, ind, math.exp(x), n_max)) - budget

    if excess(x_lo) == 0.0:
        x = x_lo
    elif excess(x_hi) >= 0.0:  # not expected (nothing is bought at lam_hi); stay feasible
        x = x_hi
    else:
        x = brentq(excess, x_lo, x_hi, xtol=1e-11, rtol=1e-13, maxiter=_ITER)
    step = 1e-11
    while x < x_hi and excess(x) > 0.0:
        x = min(x + step, x_hi)
        step *= 4.0
    return _finish(d, ind, *_plan_for_price(d, ind, math.exp(x), n_max))


def _fill_with_paths(d, ind, budget, shared, ded) -> Allocation:
    """Spend the whole budget on paths, keeping each component's useful samples as they are
    (none of them may exceed r_j n, which only loosens as n grows)."""
    per_path = max(d.cost, MIN_COST)
    spent = sum(shared[j] * max(c.cost, MIN_COST) + ded[j] * max(c.dedicated_cost or 0.0, MIN_COST)
                for j, c in ind.items())
    n = (budget - spent) / per_path
    n = max(n, max([shared[j] / c.rate for j, c in ind.items() if c.rate > 0.0], default=0.0))
    return _finish(d, ind, n, shared, ded)


def _finish(d, ind, n, shared, ded) -> Allocation:
    shared = {j: (min(max(shared[j], 0.0), c.rate * n) if c.rate > 0.0 else 0.0) for j, c in ind.items()}
    ded = {j: (max(ded.get(j, 0.0), 0.0) if c.dedicated_cost is not None else 0.0) for j, c in ind.items()}
    keep = {j: (shared[j] / (c.rate * n) if c.rate > 0.0 and n > 0.0 else 0.0) for j, c in ind.items()}
    keep = {j: min(1.0, max(0.0, q)) for j, q in keep.items()}
    seconds = {"D": n * max(d.cost, MIN_COST)}
    seconds.update({j: shared[j] * max(c.cost, MIN_COST) + ded[j] * max(c.dedicated_cost or 0.0, MIN_COST)
                    for j, c in ind.items()})
    m = {j: shared[j] + ded[j] for j in ind}
    gain = (_value(d, n) - _value(d, 0.0)) + sum(_value(c, m[j]) - _value(c, 0.0) for j, c in ind.items())
    return Allocation(n, m, ded, keep, seconds, gain)


def objective(d: ComponentModel, ind: dict[str, ComponentModel], n: float, m: dict[str, float]) -> float:
    """G(n, m) (up to a constant): the quantity :func:`allocate` maximises (m: all sources)."""
    return _value(d, n) + sum(_value(c, m[j]) for j, c in ind.items())
