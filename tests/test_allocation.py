"""Water-filling allocation (app.interactive.allocation) against brute-force optima and edge cases."""
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from app.interactive.allocation import ComponentModel, allocate, objective


def feasible(d, ind, a, budget, tol=1e-6):
    cost = a.paths * d.cost + sum(a.samples[j] * c.cost for j, c in ind.items())
    assert cost <= budget * (1 + tol) + 1e-12
    for j, c in ind.items():
        assert -1e-9 <= a.samples[j] <= c.rate * a.paths * (1 + 1e-9) + 1e-9
        assert 0.0 <= a.keep[j] <= 1.0


def brute_force(d, ind, budget, starts=12, seed=0):
    """Best objective found by SLSQP from many random feasible starts (variables scaled by budget)."""
    names = list(ind)
    scale = np.array([budget / d.cost] + [budget / ind[j].cost for j in names])

    def unpack(z):
        return z[0] * scale[0], {j: z[i + 1] * scale[i + 1] for i, j in enumerate(names)}

    def f(z):
        n, m = unpack(np.maximum(z, 0))
        return -objective(d, ind, n, m)

    cons = [{"type": "ineq", "fun": lambda z: 1.0 - (unpack(z)[0] * d.cost +
                                                       sum(unpack(z)[1][j] * ind[j].cost for j in names)) / budget}]
    for i, j in enumerate(names):
        cons.append({"type": "ineq", "fun": lambda z, i=i, j=j: (ind[j].rate * unpack(z)[0] - unpack(z)[1][j])
                     / scale[i + 1]})
    rng = np.random.default_rng(seed)
    best = -math.inf
    for _ in range(starts):
        z0 = rng.dirichlet(np.ones(len(names) + 1)) * 0.9
        z0[1:] = np.minimum(z0[1:], [ind[j].rate * z0[0] * scale[0] / scale[i + 1] for i, j in enumerate(names)])
        r = minimize(f, z0, method="SLSQP", bounds=[(0, 1)] * (len(names) + 1), constraints=cons,
                     options={"ftol": 1e-14, "maxiter": 500})
        if r.success or r.status in (8, 9):
            n, m = unpack(np.maximum(r.x, 0))
            cost = n * d.cost + sum(m[j] * ind[j].cost for j in names)
            if cost <= budget * (1 + 1e-6) and all(m[j] <= ind[j].rate * n * (1 + 1e-6) + 1e-6 for j in names):
                best = max(best, -r.fun)
    return best


def random_case(rng, k):
    d = ComponentModel(weight=rng.uniform(0.1, 5), noise=rng.uniform(0.1, 3), cost=rng.uniform(1e-7, 3e-6),
                       samples=rng.choice([0.0, rng.uniform(0, 1e6)]), rate=1.0)
    ind = {}
    for j in ("ID", "IG", "IS", "H")[:k]:
        ind[j] = ComponentModel(weight=rng.choice([0.0, rng.uniform(0.01, 20)], p=[0.15, 0.85]),
                                noise=rng.uniform(0.05, 5), cost=rng.uniform(1e-7, 8e-6),
                                samples=rng.choice([0.0, rng.uniform(0, 1e6)]), rate=rng.uniform(0.05, 1.0))
    return d, ind


@pytest.mark.parametrize("case", range(40))
def test_water_filling_matches_a_brute_force_optimum(case):
    rng = np.random.default_rng(1000 + case)
    d, ind = random_case(rng, 1 + case % 4)
    budget = float(rng.uniform(1e-3, 0.1))
    a = allocate(d, ind, budget)
    feasible(d, ind, a, budget)
    ours = objective(d, ind, a.paths, a.samples)
    best = brute_force(d, ind, budget)
    assert math.isfinite(best)  # the general solver found feasible points to compare with
    # ours is optimal: no feasible point found by the general solver beats it beyond its tolerance
    assert ours >= best - 1e-7 * max(1.0, abs(best)), (ours, best)


def test_zero_weight_components_get_nothing_and_the_budget_is_spent():
    d = ComponentModel(1.0, 1.0, 1e-6)
    ind = {"ID": ComponentModel(2.0, 1.0, 2e-6, rate=0.8), "IG": ComponentModel(0.0, 1.0, 2e-6, rate=0.5)}
    a = allocate(d, ind, 0.01)
    assert a.samples["IG"] == 0.0 and a.keep["IG"] == 0.0
    assert a.samples["ID"] > 0
    assert sum(a.seconds.values()) == pytest.approx(0.01, rel=1e-6)


def test_zero_variance_and_absent_components_get_nothing():
    d = ComponentModel(1.0, 1.0, 1e-6)
    ind = {"ID": ComponentModel(2.0, 0.0, 2e-6, rate=0.8), "IS": ComponentModel(5.0, 1.0, 2e-6, rate=0.0)}
    a = allocate(d, ind, 0.01)
    assert a.samples == {"ID": 0.0, "IS": 0.0}
    assert a.paths * 1e-6 == pytest.approx(0.01)


def test_all_weights_zero_renders_d_with_the_whole_budget():
    d = ComponentModel(0.0, 1.0, 1e-6)
    ind = {"ID": ComponentModel(0.0, 1.0, 2e-6, rate=0.8)}
    a = allocate(d, ind, 0.02)
    assert a.paths == pytest.approx(2e4) and a.samples["ID"] == 0.0


def test_zero_cost_and_zero_budget_are_defined():
    d = ComponentModel(1.0, 1.0, 0.0)
    ind = {"ID": ComponentModel(1.0, 1.0, 0.0, rate=0.5)}
    a = allocate(d, ind, 1e-3)
    assert math.isfinite(a.paths) and a.paths > 0 and a.samples["ID"] <= 0.5 * a.paths * (1 + 1e-12)
    z = allocate(ComponentModel(1.0, 1.0, 1e-6), {"ID": ComponentModel(1.0, 1.0, 1e-6, rate=0.5)}, 0.0)
    assert z.paths == 0.0 and z.samples["ID"] == 0.0


def test_a_budget_below_one_sample_is_a_fraction_of_a_path():
    a = allocate(ComponentModel(1.0, 1.0, 1e-3), {"ID": ComponentModel(1.0, 1.0, 2e-3, rate=1.0)}, 1e-4)
    assert 0.0 < a.paths < 1.0  # the caller rounds up to its minimum batch


def test_single_component_takes_everything():
    a = allocate(ComponentModel(1.0, 1.0, 1e-6), {}, 0.005)
    assert a.paths == pytest.approx(5000.0)


def test_an_important_expensive_component_is_capped_by_paths_and_raises_them():
    # ID is worth far more than D: every path that can continue does (q = 1), and paths are
    # bought beyond what D alone would justify.
    d = ComponentModel(0.01, 1.0, 1e-6)
    ind = {"ID": ComponentModel(100.0, 1.0, 4e-6, rate=0.5)}
    a = allocate(d, ind, 0.01)
    assert a.keep["ID"] == pytest.approx(1.0)
    assert a.paths * 1e-6 + a.samples["ID"] * 4e-6 == pytest.approx(0.01, rel=1e-6)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError):
        allocate(ComponentModel(1.0, float("nan"), 1e-6), {}, 0.01)
    with pytest.raises(ValueError):
        allocate(ComponentModel(1.0, 1.0, 1e-6), {}, -1.0)


@pytest.mark.parametrize("budget", [1e-9, 1e-6, 1e3])
def test_huge_and_tiny_budgets(budget):
    d = ComponentModel(1.0, 1.0, 1e-6, samples=10.0)
    ind = {"ID": ComponentModel(3.0, 2.0, 3e-6, rate=0.7, samples=5.0), "H": ComponentModel(0.5, 1.0, 5e-6, rate=0.2)}
    a = allocate(d, ind, budget)
    feasible(d, ind, a, budget)
    assert a.paths > 0


def brute_force_dedicated(d, ind, budget, starts=12, seed=0):
    """Best objective over (n, shared s_j <= r_j n, dedicated d_j >= 0) by SLSQP from random starts."""
    names = list(ind)
    k = len(names)
    scale = np.array([budget / d.cost] + [budget / ind[j].cost for j in names]
                     + [budget / ind[j].dedicated_cost for j in names])

    def unpack(z):
        z = np.maximum(z, 0) * scale
        return z[0], dict(zip(names, z[1:1 + k])), dict(zip(names, z[1 + k:]))

    def cost(z):
        n, s, dd = unpack(z)
        return n * d.cost + sum(s[j] * ind[j].cost + dd[j] * ind[j].dedicated_cost for j in names)

    def f(z):
        n, s, dd = unpack(z)
        return -objective(d, ind, n, {j: s[j] + dd[j] for j in names})

    cons = [{"type": "ineq", "fun": lambda z: 1.0 - cost(z) / budget}]
    for i, j in enumerate(names):
        cons.append({"type": "ineq", "fun": lambda z, j=j: (ind[j].rate * unpack(z)[0] - unpack(z)[1][j])
                     / (budget / ind[j].cost)})
    rng = np.random.default_rng(seed)
    best = -math.inf
    for _ in range(starts):
        z0 = rng.dirichlet(np.ones(2 * k + 1)) * 0.9
        for i, j in enumerate(names):
            z0[1 + i] = min(z0[1 + i], ind[j].rate * z0[0] * scale[0] / scale[1 + i])
        r = minimize(f, z0, method="SLSQP", bounds=[(0, 1)] * (2 * k + 1), constraints=cons,
                     options={"ftol": 1e-14, "maxiter": 800})
        n, s, dd = unpack(r.x)
        if cost(r.x) <= budget * (1 + 1e-6) and all(s[j] <= ind[j].rate * n * (1 + 1e-6) + 1e-6 for j in names):
            best = max(best, -r.fun)
    return best


@pytest.mark.parametrize("case", range(30))
def test_water_filling_with_dedicated_sources_matches_a_brute_force_optimum(case):
    rng = np.random.default_rng(5000 + case)
    d, ind = random_case(rng, 1 + case % 4)
    for c in ind.values():
        c.dedicated_cost = c.cost * float(rng.uniform(1.0, 4.0)) + d.cost * float(rng.uniform(0.2, 1.5))
    budget = float(rng.uniform(1e-3, 0.1))
    a = allocate(d, ind, budget)
    cost = a.paths * d.cost + sum((a.samples[j] - a.dedicated[j]) * c.cost + a.dedicated[j] * c.dedicated_cost
                                  for j, c in ind.items())
    assert cost <= budget * (1 + 1e-6)
    for j, c in ind.items():
        assert a.samples[j] - a.dedicated[j] <= c.rate * a.paths * (1 + 1e-9) + 1e-9
        assert a.dedicated[j] >= 0.0
    ours = objective(d, ind, a.paths, a.samples)
    best = brute_force_dedicated(d, ind, budget)
    assert math.isfinite(best)
    assert ours >= best - 1e-7 * max(1.0, abs(best)), (ours, best)


def test_a_capped_valuable_component_buys_dedicated_samples():
    # IS is rare on screen (r = 0.02) but matters: the shared paths cannot give it enough, so
    # a dedicated estimator tops it up, and every shared path that reaches IS continues.
    d = ComponentModel(1.0, 1.0, 1e-6, samples=100.0)
    ind = {"IS": ComponentModel(1.0, 1.0, 3e-6, samples=1.0, rate=0.02, dedicated_cost=5e-6)}
    a = allocate(d, ind, 0.01)
    assert a.keep["IS"] == pytest.approx(1.0)
    assert a.dedicated["IS"] > 0.0
