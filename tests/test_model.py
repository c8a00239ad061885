"""The multivariable Bouc-Wen model (Eq. 4): shapes, exactness, rate independence."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from mbwpipe import BoucWenParams, simulate, simulate_state
from mbwpipe.errors import InputError
from mbwpipe.protocols import triangle


def siso(D=0.17, A=0.06, B=0.007, G=0.0016):
    return BoucWenParams(D=[[D]], A=[[A]], B=[[B]], Gamma=[[G]])


def test_siso_matches_closed_form_on_a_rising_ramp():
    # u rising from 0 with h >= 0: dh/du = A - (B + Gamma) h  =>  h = A/(B+G) (1 - exp(-(B+G) u))
    p = siso()
    u = np.linspace(0.0, 200.0, 2001)
    h = simulate_state(p, u[:, None])[:, 0]
    b = 0.007 + 0.0016
    exact = 0.06 / b * (1 - np.exp(-b * u))
    np.testing.assert_allclose(h, exact, rtol=0, atol=1e-12)


def test_one_jump_equals_a_fine_ramp():
    # a 200 V step in one sample is integrated as accurately as 20,000 small steps
    p = siso()
    coarse = simulate(p, np.array([[0.0], [200.0], [-150.0]]))
    fine_path = np.concatenate([np.linspace(0, 200, 20001), np.linspace(200, -150, 35001)[1:]])
    fine = simulate(p, fine_path[:, None])
    np.testing.assert_allclose(coarse[1], fine[20000], atol=1e-11)
    np.testing.assert_allclose(coarse[2], fine[-1], atol=1e-11)


def test_matches_an_independent_ode_solution(ideal_rig):
    # the paper's 3x3 model against solve_ivp in the input domain with tight tolerances
    p = ideal_rig.params
    t = np.linspace(0, 2.5, 2501)
    U = np.column_stack([triangle(t, amplitude=200, frequency_hz=0.4), 120 * np.sin(2 * np.pi * 0.7 * t),
                         -80 * np.sin(2 * np.pi * 1.1 * t)])
    H = simulate_state(p, U)

    def rhs(s, h, q):
        du = U[q + 1] - U[q]
        return p.A @ du - p.B @ (np.abs(du) * h) - p.Gamma @ (du * np.abs(h))

    h = np.zeros(3)
    ref = [h]
    for q in range(len(t) - 1):
        sol = solve_ivp(rhs, (0, 1), h, args=(q,), rtol=1e-12, atol=1e-14, method="DOP853")
        h = sol.y[:, -1]
        ref.append(h)
    np.testing.assert_allclose(H, np.array(ref), atol=1e-9)


def test_rate_independence_two_speeds(ideal_rig):
    # the same voltage path at 0.4 Hz and at 4 Hz, both sampled at 10 kHz
    p = ideal_rig.params
    slow_t = np.arange(0, 2.5, 1e-4)
    fast_t = np.arange(0, 0.25, 1e-4)
    slow = np.zeros((len(slow_t), 3))
    fast = np.zeros((len(fast_t), 3))
    slow[:, 0] = triangle(slow_t, amplitude=200, frequency_hz=0.4)
    fast[:, 0] = triangle(fast_t, amplitude=200, frequency_hz=4.0)
    slow[:, 2] = 0.5 * slow[:, 0]
    fast[:, 2] = 0.5 * fast[:, 0]
    Ys, Yf = simulate(p, slow), simulate(p, fast)
    # every 10th slow sample is at the same voltage as a fast sample
    np.testing.assert_allclose(Ys[::10], Yf, atol=1e-10)


MOVING = {"first": (1.0, 0.0), "second": (0.0, 1.0), "both": (1.0, -0.5)}  # input j's path: weight_j x u


@settings(max_examples=90, deadline=None, derandomize=True)
@example(vertices=[0.5, -2.0], slow=2, fast=1, moving="both")  # two states crossing zero in one step (a fixed bug)
# one input alone moving: the fine path takes the single-input closed form (steps of 3-4 V, |M_jj| << PHI_SERIES_MAX),
# the coarse one's 60-70 V steps partly the generic step: the two must agree
@example(vertices=[200.0, -150.0, 80.0], slow=20, fast=3, moving="first")
@example(vertices=[200.0, -150.0, 80.0], slow=20, fast=3, moving="second")
@given(
    vertices=st.lists(st.floats(-220, 220), min_size=2, max_size=8),
    slow=st.integers(2, 40),
    fast=st.integers(1, 3),
    moving=st.sampled_from(sorted(MOVING)),
)
def test_rate_independence_property(vertices, slow, fast, moving):
    """Any piecewise-linear path, sampled finely or coarsely through its vertices, gives the same output.

    ``moving`` draws which inputs move: only the first or only the second (the other held at exactly 0 V, so
    every step has one input moving and the kernel's single-input closed form runs), or both (the
    multi-input affine block).
    """
    # 3 outputs, 2 inputs (the third state, driven but not fed back, rides along)
    p = BoucWenParams(D=[[0.16, 0.01], [-0.02, 0.18], [0.01, -0.015]], A=[[0.06, 0.004], [-0.01, 0.07], [0.003, 0.002]],
                      B=[[0.007, 0.0003], [-0.0002, 0.005], [0.0004, -0.0003]],
                      Gamma=[[0.0015, -0.0001], [0.0001, -0.0004], [0.0002, 0.0001]])
    v = np.array([0.0, *vertices])
    weights = np.array(MOVING[moving])

    def path(m):
        seg = [np.linspace(a, b, m + 1)[:-1] for a, b in zip(v[:-1], v[1:])]
        u = np.concatenate(seg + [v[-1:]])
        return u[:, None] * weights[None, :]

    Y1 = simulate(p, path(slow * fast))
    Y2 = simulate(p, path(fast))
    np.testing.assert_allclose(Y1[::slow], Y2, atol=1e-9)


def test_odd_symmetry_reading_of_the_B_term():
    # with B multiplying the signed state (Eq. 4), y(-U) = -y(U) from h = 0; the |h| reading of Eq. 7 breaks it
    p = siso(B=0.007, G=0.0016)
    u = triangle(np.linspace(0, 5, 5001), amplitude=200, frequency_hz=0.4)[:, None]
    np.testing.assert_allclose(simulate(p, -u), -simulate(p, u), atol=1e-12)


@pytest.mark.parametrize("n,k", [(1, 1), (2, 3), (3, 2), (3, 3), (4, 2), (1, 4)])
def test_shapes(n, k):
    rng = np.random.default_rng(n * 10 + k)
    p = BoucWenParams(D=rng.normal(0.1, 0.02, (n, k)), A=rng.normal(0.04, 0.01, (n, k)),
                      B=np.full((n, k), 0.005), Gamma=np.full((n, k), 0.001))
    U = rng.uniform(-100, 100, (50, k))
    Y = simulate(p, U)
    assert Y.shape == (50, n)
    assert np.all(np.isfinite(Y))
    assert p.inputs == tuple(f"u{j + 1}" for j in range(k))


def test_over_actuated_padding_columns_have_no_effect():
    # k > n: columns j >= n of B and Gamma multiply the zero padding of h^ (Sec. III)
    base = dict(D=[[0.1, 0.02, 0.03]], A=[[0.04, 0.01, 0.01]], B=[[0.005, 0.0, 0.0]], Gamma=[[0.001, 0.0, 0.0]])
    other = dict(base, B=[[0.005, 0.3, -0.2]], Gamma=[[0.001, 0.5, 0.1]])
    U = np.random.default_rng(0).uniform(-100, 100, (200, 3))
    np.testing.assert_array_equal(simulate(BoucWenParams(**base), U), simulate(BoucWenParams(**other), U))


def test_under_actuated_extra_states_do_not_feed_back():
    # k < n: h_i for i >= k is driven by the inputs but never fed back
    p = BoucWenParams(D=[[0.1], [0.02]], A=[[0.04], [0.01]], B=[[0.005], [0.002]], Gamma=[[0.001], [0.0005]])
    u = np.linspace(0, 150, 301)[:, None]
    h = simulate_state(p, u)
    h0 = simulate_state(BoucWenParams(D=[[0.1]], A=[[0.04]], B=[[0.005]], Gamma=[[0.001]]), u)
    np.testing.assert_allclose(h[:, 0], h0[:, 0], atol=0)
    # h_2' = A_21 u' - B_21 |u'| h_1 - G_21 u' |h_1| with u rising: integrate by the trapezoid rule
    dh = 0.01 - (0.002 + 0.0005) * h0[:, 0]
    ref = np.concatenate([[0.0], np.cumsum(0.5 * (dh[1:] + dh[:-1]) * np.diff(u[:, 0]))])
    np.testing.assert_allclose(h[:, 1], ref, atol=1e-5)


def test_initial_state():
    p = siso()
    Y = simulate(p, np.zeros((3, 1)), h0=[2.0])
    np.testing.assert_allclose(Y[:, 0], -2.0)


def test_params_are_immutable_and_validated():
    p = siso()
    with pytest.raises(ValueError):
        p.D[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.D = np.zeros((1, 1))  # type: ignore[misc]
    with pytest.raises(InputError, match="shape"):
        BoucWenParams(D=[[1.0, 2.0]], A=[[1.0]], B=[[1.0]], Gamma=[[1.0]])
    with pytest.raises(InputError, match="non-finite"):
        BoucWenParams(D=[[np.nan]], A=[[1.0]], B=[[1.0]], Gamma=[[1.0]])
    with pytest.raises(InputError, match="distinct"):
        BoucWenParams(D=[[1.0, 1.0]], A=[[1.0, 1.0]], B=[[1.0, 1.0]], Gamma=[[1.0, 1.0]], inputs=("x", "x"))
    assert p.replace(D=[[0.2]]).D[0, 0] == 0.2
    assert p == siso() and p != siso(D=0.2)


def test_simulate_rejects_bad_inputs():
    p = siso()
    with pytest.raises(InputError, match="shape"):
        simulate(p, np.zeros((10, 2)))
    with pytest.raises(InputError, match="non-finite"):
        simulate(p, np.array([[0.0], [np.nan]]))


def test_single_input_closed_form_matches_ode_with_crossings(ideal_rig):
    # one input alone moving takes the closed-form path: big steps with sign changes of h, against solve_ivp
    p = ideal_rig.params
    for j in range(3):
        U = np.zeros((5, 3))
        U[:, j] = [0.0, 200.0, -150.0, 50.0, -30.0]
        H = simulate_state(p, U)
        h = np.zeros(3)
        for q in range(4):
            du = U[q + 1] - U[q]
            sol = solve_ivp(lambda s, hh: p.A @ du - p.B @ (np.abs(du) * hh) - p.Gamma @ (du * np.abs(hh)),
                            (0, 1), h, rtol=1e-12, atol=1e-14, method="DOP853")
            h = sol.y[:, -1]
            np.testing.assert_allclose(H[q + 1], h, atol=1e-9)


def _generic_states(p, U):
    """Reference: every sample through the generic step (sub-steps, located sign changes), from h = 0."""
    from mbwpipe._kernels import general_step

    n, k = p.shape
    m = min(n, k)
    h, sg = np.zeros(n), np.ones(m)
    work, M = np.empty((7, max(n, k))), np.empty((n, m))
    out = [h.copy()]
    for q in range(1, len(U)):
        general_step(h, sg, U[q] - U[q - 1], p.A, p.B, p.Gamma, work, M)
        out.append(h.copy())
    return np.array(out)


def _mixed_path(k, seed=3):
    """Runs of every kind: one input alone (ramps, reversals, 60 V jumps), holds, all inputs, and a
    quantised second input (one input moving, then two, sample by sample)."""
    rng = np.random.default_rng(seed)
    pieces, u = [], np.zeros(k)
    for _ in range(30):
        kind = rng.integers(5)
        if kind == 4:
            d = np.zeros(k)
            d[0] = rng.choice([-1, 1]) * rng.uniform(0.5, 3.0)
            for s in range(rng.integers(20, 200)):
                step = d.copy()
                if k > 1 and s % 3 == 0:
                    step[-1] = 0.4 * rng.choice([-1, 1])
                u = np.clip(u + step, -220, 220)
                pieces.append(u.copy())
            continue
        steps = rng.integers(5, 120)
        d = np.zeros(k)
        if kind == 0:
            d[rng.integers(k)] = rng.choice([-1, 1]) * rng.uniform(0.5, 8.0)
        elif kind == 1:
            d = rng.uniform(-3.0, 3.0, k)
        elif kind == 2:
            d[rng.integers(k)] = rng.choice([-60.0, 60.0])
            steps = 2
        else:
            steps = 10
        for _ in range(steps):
            u = np.clip(u + d, -220, 220)
            pieces.append(u.copy())
    return np.vstack([np.zeros(k), *pieces])


def _drawn_params(n, k, seed):
    """A plant away from the paper's: direct gains dominant, couplings and Gamma of either sign."""
    rng = np.random.default_rng(seed)
    eye = np.eye(n, k)
    D = 0.15 * eye + rng.uniform(-0.03, 0.03, (n, k))
    A = 0.4 * D + rng.uniform(-0.005, 0.005, (n, k))
    B = 0.006 * eye + rng.uniform(0.0, 0.0008, (n, k))
    G = rng.uniform(-0.5, 0.5, (n, k)) * B
    return BoucWenParams(D=D, A=A, B=B, Gamma=G)


@pytest.mark.parametrize("n,k", [(3, 3), (2, 3), (3, 2), (1, 1), (1, 3), (4, 2)])
def test_fast_paths_agree_with_the_generic_step(ideal_rig, n, k):
    # the unrolled runs (closed form for one input, affine block for several) and their hand-over to the
    # generic step must agree with the generic step alone, signs of the fed-back states included: a state
    # that changes sign while another input moves alone must have the right sign when its own input moves
    P = ideal_rig.params
    if n <= 3 and k <= 3:
        p = BoucWenParams(D=P.D[:n, :k], A=P.A[:n, :k], B=P.B[:n, :k], Gamma=P.Gamma[:n, :k])
    else:
        p = _drawn_params(n, k, seed=n * 10 + k)
    U = _mixed_path(k)
    H = simulate_state(p, U)
    ref = _generic_states(p, U)
    assert np.abs(ref).max() > 1.0  # the path does exercise the hysteresis
    np.testing.assert_allclose(H, ref, atol=1e-11)


def test_simulate_into_a_given_buffer():
    p = siso()
    U = np.linspace(0.0, 100.0, 50)[:, None]
    buf = np.full((50, 1), np.nan)
    assert simulate(p, U, out=buf) is buf
    np.testing.assert_array_equal(buf, simulate(p, U))
    with pytest.raises(InputError, match="out must be"):
        simulate(p, U, out=np.empty((49, 1)))


def test_a_step_too_large_to_integrate_is_a_clear_error():
    # 1e12 V in one sample would need ~1e11 sub-steps: refused, not hung on or returned as garbage
    p = siso()
    with pytest.raises(InputError, match="too large"):
        simulate(p, np.array([[0.0], [1e12]]))
    P = BoucWenParams(D=np.eye(3) * 0.1, A=np.eye(3) * 0.05, B=np.eye(3) * 0.007, Gamma=np.eye(3) * 0.001)
    with pytest.raises(InputError, match="too large"):
        simulate(P, np.array([[0.0, 0.0, 0.0], [1e12, 3e11, 0.0]]))
    assert np.isfinite(simulate(p, np.array([[0.0], [1e6]]))).all()  # a megavolt is still integrated


@pytest.mark.parametrize("seed", [1, 2])
def test_fast_paths_agree_with_the_generic_step_on_drawn_plants(seed):
    p = _drawn_params(3, 3, seed)
    U = _mixed_path(3, seed=seed + 10)
    np.testing.assert_allclose(simulate_state(p, U), _generic_states(p, U), atol=1e-11)


def test_model_size_is_checked_where_parameters_are_made():
    big = np.eye(13)
    with pytest.raises(InputError, match="1 to 12"):
        BoucWenParams(D=big, A=big, B=big, Gamma=big)


def test_integration_steps_count_the_cut_steps():
    from mbwpipe._kernels import EPS_SUBSTEP
    from mbwpipe.model import integration_steps

    p = siso(B=0.007, G=0.0016)  # |B| + |Gamma| = 0.0086 per V
    U = np.linspace(0.0, 10.0, 101)[:, None]  # 0.1 V per sample: eps 8.6e-4, no cut
    assert integration_steps(p, U) == 100
    jump = np.vstack([U, [[110.0]]])  # one step of 100 V: eps 0.86, cut into ceil(0.86 / EPS_SUBSTEP) sub-steps
    assert integration_steps(p, jump) == 100 + int(np.ceil(0.0086 * 100.0 / EPS_SUBSTEP))
    # over-actuated: the padded columns of B and Gamma (j >= n) feed nothing back and cut nothing
    wide = BoucWenParams(D=[[0.1, 0.1]], A=[[0.04, 0.04]], B=[[0.007, 50.0]], Gamma=[[0.0016, 50.0]])
    assert integration_steps(wide, np.column_stack([U[:, 0], 10 * U[:, 0]])) == 100


def test_integration_steps_stop_at_a_limit_and_count_bad_steps_as_the_most():
    from mbwpipe._kernels import MAX_SUBSTEPS
    from mbwpipe.model import integration_steps

    p = BoucWenParams(D=np.eye(2) * 0.1, A=np.eye(2) * 0.05, B=np.eye(2) * 0.007, Gamma=np.eye(2) * 0.001)
    U = np.zeros((1001, 2))
    U[500:, 1] = 1e3  # one step of 1 kV on the second input: eps 8, 160 sub-steps
    assert integration_steps(p, U) == 999 + 160
    # the count stops past the limit: larger than it, smaller than the total
    assert 100 < integration_steps(p, U, limit=100) < 999 + 160
    U[700, 0] = np.nan  # a non-finite input on one axis counts as the most steps, whatever the other
    assert integration_steps(p, U) == 997 + 160 + 2 * MAX_SUBSTEPS


def test_steps_exceed_agrees_with_the_count_whether_the_bound_decides_or_not():
    from mbwpipe.model import integration_steps, steps_exceed

    p = BoucWenParams(D=np.eye(2) * 0.1, A=np.eye(2) * 0.05, B=np.eye(2) * 0.007, Gamma=np.eye(2) * 0.001)
    U = np.zeros((1001, 2))
    U[500:, 1] = 1e3  # 999 steps of one sample and one of 160 sub-steps: 1159
    total = integration_steps(p, U)
    for limit in (100.0, 1158.0, 1159.0, 5000.0, 1e9):  # the bound (1000 + 8 / 0.05 = 1160) decides only above it
        assert steps_exceed(p, U, limit) == (total > limit)
        assert steps_exceed(p, U, limit, variation=np.array([0.0, 1e3])) == (total > limit)
    U[700, 0] = np.nan  # a NaN bound: counted (two steps of MAX_SUBSTEPS each)
    assert steps_exceed(p, U, 1e5) and not steps_exceed(p, U, 3e6)
