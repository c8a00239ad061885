"""Reference trajectories for the compensator (mbwpipe.references): amplitudes, shapes, timing."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe import BoucWenParams
from mbwpipe.errors import InputError
from mbwpipe.protocols import sine, triangle
from mbwpipe.references import builtin, lissajous, model_strokes, triangle_amplitudes, triangles

RATE_HZ = 1000.0


def linear_model(D, outputs=()):
    """A model without hysteresis (A = 0 keeps h at 0): output D U exactly, µm."""
    D = np.asarray(D, dtype=float)
    return BoucWenParams(D=D, A=np.zeros_like(D), B=np.full_like(D, 0.005), Gamma=np.full_like(D, 0.001),
                         outputs=tuple(outputs))


def test_model_strokes_of_a_linear_model():
    # output i is driven by input min(i, k-1) at ±200 V: peak-to-peak 400 V x |D_ij|
    p = linear_model([[0.15, 0.02], [-0.01, 0.12], [0.03, -0.05]])  # 3 outputs, 2 inputs
    np.testing.assert_allclose(model_strokes(p), [400 * 0.15, 400 * 0.12, 400 * 0.05], rtol=1e-12)
    np.testing.assert_allclose(model_strokes(p, amplitude_v=50.0), [100 * 0.15, 100 * 0.12, 100 * 0.05], rtol=1e-12)


def test_model_strokes_include_the_hysteresis(ideal_rig):
    # the paper's model: the hysteresis state takes part of the linear stroke D U away
    p = ideal_rig.params
    strokes = model_strokes(p)
    linear = 400.0 * np.abs(np.diag(p.D))
    assert np.all(strokes > 0.3 * linear) and np.all(strokes < linear)


def test_triangle_amplitudes_paper_values_or_stroke_ratio():
    D = [[0.15, 0.0, 0.0], [0.0, 0.14, 0.0], [0.0, 0.0, 0.02]]
    paper = linear_model(D, outputs=("z", "x", "y"))  # named x, y, z in any order: the paper's, by name
    np.testing.assert_array_equal(triangle_amplitudes(paper), [3.0, 20.0, 20.0])
    other = linear_model(D, outputs=("a", "b", "c"))
    np.testing.assert_allclose(triangle_amplitudes(other), 20.0 / 55.0 * 400 * np.array([0.15, 0.14, 0.02]),
                               rtol=1e-12)


def test_triangles_one_axis_at_a_time():
    p = linear_model([[0.15, 0.01, 0.0], [0.0, 0.14, 0.0]], outputs=("a", "b"))  # 2 outputs, 3 inputs
    refs = triangles(p, rate_hz=RATE_HZ, amplitudes_um=[5.0, 2.0])
    assert [r.name for r in refs] == ["tri_a", "tri_b"]
    for i, (r, amp) in enumerate(zip(refs, (5.0, 2.0))):
        assert r.t.shape == (7501,) and r.R.shape == (7501, 2)  # 3 periods at 0.4 Hz, 7.5 s
        np.testing.assert_allclose(r.t, np.arange(7501) / RATE_HZ)
        np.testing.assert_array_equal(r.R[:, i], triangle(r.t, amplitude=amp, frequency_hz=0.4))
        assert np.all(r.R[:, 1 - i] == 0.0)  # the other axis at 0 µm
        assert r.R[0, i] == 0.0 and np.abs(r.R[:, i]).max() == pytest.approx(amp)
        assert "µm" in r.description
    # without amplitudes: 20/55 of each axis' stroke
    auto = triangles(p, rate_hz=RATE_HZ)
    np.testing.assert_allclose([np.abs(r.R).max() for r in auto], triangle_amplitudes(p), rtol=1e-12)


def test_lissajous_on_the_first_two_outputs():
    p = linear_model(np.eye(3) * 0.15)
    ref = lissajous(p, rate_hz=RATE_HZ)
    assert ref.name == "lissajous" and ref.R.shape == (10001, 3)
    np.testing.assert_array_equal(ref.R[:, 0], sine(ref.t, amplitude=20.0, frequency_hz=0.4))
    np.testing.assert_array_equal(ref.R[:, 1], sine(ref.t, amplitude=20.0, frequency_hz=0.3))
    assert np.all(ref.R[:, 2] == 0.0)
    np.testing.assert_allclose(ref.R[-1], ref.R[0], atol=1e-12)  # 10 s: one full figure, back to the start
    one = lissajous(linear_model([[0.15]]), rate_hz=RATE_HZ, amplitude_um=5.0)
    assert one.R.shape == (10001, 1) and np.abs(one.R).max() == pytest.approx(5.0)


def test_builtin_sets():
    p = linear_model(np.eye(2, 3) * 0.15)  # 2 outputs, 3 inputs
    assert [r.name for r in builtin("triangles", p, rate_hz=RATE_HZ)] == ["tri_y1", "tri_y2"]
    assert [r.name for r in builtin("lissajous", p, rate_hz=RATE_HZ)] == ["lissajous"]
    assert [r.name for r in builtin("paper", p, rate_hz=RATE_HZ)] == ["tri_y1", "tri_y2", "lissajous"]
    with pytest.raises(InputError, match="unknown reference 'circle'"):
        builtin("circle", p)
