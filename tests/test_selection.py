"""diagnose.selection on designs made by hand: forward selection with backward re-testing, Shapley attribution."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mbwpipe.diagnose.candidates import FORMS, Design, form_key
from mbwpipe.diagnose.selection import cv, forward_backward, select, shapley

CREEP = form_key("creep", "input")
ASYM = form_key("asymmetry", "input, quadratic")
DYN = form_key("dynamics", "one mode")


def design(columns, y, units=8):
    """A one-output design: per unit, the offset-free normal equations of columns (name -> (N,) array) and y.

    The first column is a classical sensitivity (a constant gain on a random regressor); every other form of
    the library gets a column of noise, so that it exists and explains nothing."""
    rng = np.random.default_rng(1)
    N = y.size
    keys = [form_key(f, v) for f in FORMS for v in FORMS[f] if f != "drift"]
    cols = {k: columns.get(k, rng.standard_normal(N)) for k in keys}
    X = np.column_stack([rng.standard_normal(N)] + [cols[k] for k in keys])
    blocks = {k: [1 + i] for i, k in enumerate(keys)}
    P = X.shape[1]
    G = np.zeros((units, 2, 1, P, P))
    b = np.zeros((units, 2, 1, P))
    c = np.zeros((units, 2, 1))
    parts = np.array_split(np.arange(N), units)
    for u, idx in enumerate(parts):
        for v in (0, 1):
            G[u, v, 0] = X[idx].T @ X[idx]
            b[u, v, 0] = X[idx].T @ y[idx]
            c[u, v, 0] = y[idx] @ y[idx]
    units_ = [(u, np.ones(len(idx), bool)) for u, idx in enumerate(parts)]
    return Design(blocks, {k: 1 for k in keys}, G, b, c, tuple(len(i) for i in parts), 1, ((50.0, 0.01),) * 2), units_


def test_an_effect_accepted_early_is_dropped_when_later_ones_explain_its_part():
    rng = np.random.default_rng(0)
    N = 4000
    x1, x2, z = rng.standard_normal(N), rng.standard_normal(N), rng.standard_normal(N)
    y = 2 * x1 + 2 * x2 + rng.standard_normal(N)  # noise power 1: the design is scaled by the noise floor
    # the dynamics column explains most of both halves at once: alone it is the best candidate
    d, units = design({CREEP: x1, ASYM: x2, DYN: x1 + x2 + 1.34 * z}, y)
    chosen, steps = forward_backward(d, units, ["creep", "dynamics", "asymmetry", "drift"])
    assert steps[0]["step"] == "add" and steps[0]["form"] == DYN
    assert sorted(chosen) == sorted([CREEP, ASYM])  # dynamics entered first, and left
    assert any(s["step"] == "drop" and s["form"] == DYN for s in steps)
    assert cv(d, units, chosen)[0] == pytest.approx(1.0, abs=0.05)  # down to the noise floor


def test_nothing_is_chosen_on_noise():
    rng = np.random.default_rng(2)
    d, units = design({}, rng.standard_normal(4000))
    out = select(d, units, {"creep": True, "dynamics": True, "asymmetry": True, "drift": True})
    assert out["chosen"] == [] and out["verdict"]["effect"] == "none"


def test_shapley_values_are_order_independent_and_add_up():
    rng = np.random.default_rng(3)
    N = 4000
    x1, x2 = rng.standard_normal(N), rng.standard_normal(N)
    x3 = 0.5 * x1 + rng.standard_normal(N)  # correlated with x1: the order of addition matters for each
    y = 2 * x1 + 1 * x2 + 1.5 * x3 + rng.standard_normal(N)
    d, units = design({CREEP: x1, ASYM: x2, DYN: x3}, y)
    chosen = [CREEP, ASYM, DYN]
    phi = shapley(d, units, chosen)
    total = cv(d, units, [])[0] - cv(d, units, chosen)[0]
    assert sum(phi.values()) == pytest.approx(total)
    for perm in itertools.permutations(chosen):  # the same values whatever the order they are given in
        assert shapley(d, units, list(perm)) == pytest.approx(phi)
    # by hand for creep: the average of its marginal drops over the 6 orders
    s = lambda keys: cv(d, units, list(keys))[0]
    by_hand = np.mean([s(p[: p.index(CREEP)]) - s(p[: p.index(CREEP) + 1]) for p in itertools.permutations(chosen)])
    assert phi[CREEP] == pytest.approx(by_hand)


def test_select_reports_forms_axes_and_attribution():
    rng = np.random.default_rng(4)
    N = 4000
    x1 = rng.standard_normal(N)
    d, units = design({form_key("creep", "output"): x1}, 2 * x1 + rng.standard_normal(N))
    out = select(d, units, {"creep": True, "dynamics": True, "asymmetry": True, "drift": True})
    v = out["verdict"]
    assert v["effect"] == "creep" and v["forms"] == {"creep": "output"} and v["effect_axes"] == {"creep": [0]}
    a = out["attribution"]
    assert a["shares"]["creep"] + a["remaining_share"] == pytest.approx(1.0)
    assert out["candidates"]["creep"]["best_form"] == "output" and out["candidates"]["creep"]["chosen_form"] == "output"
