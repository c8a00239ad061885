"""evaluate: the paper's measures on hand-made loops and on the simulated rig."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mbwpipe.compensate import CompensateOptions, run_log
from mbwpipe.errors import InputError
from mbwpipe.evaluate import PAPER_TABLE_I, evaluate, loop_stats
from mbwpipe.formats.recording import Experiment, Recording
from mbwpipe.ingest import ingest
from mbwpipe.protocols import triangle
from mbwpipe.references import builtin

T = np.arange(0, 7.5, 1e-3)


def test_parallelogram_loop():
    # ascending branch y = x + 0.5, descending y = x - 0.5: h = 1, H = 21 (x from -10 to 10)
    x = triangle(T, amplitude=10.0, frequency_hz=0.4)
    y = x + 0.5 * np.sign(np.gradient(x))
    st = loop_stats(x, y)
    assert st.gap == pytest.approx(1.0, abs=1e-9)
    assert st.range == pytest.approx(21.0, rel=0.02)
    assert st.n_reversals >= 5


def test_elliptic_loop():
    # y = B sin(wt - phi) against x = A sin(wt): the branches are 2 B sin(phi) apart at x = 0
    w = 2 * np.pi * 0.4
    x = 10 * np.sin(w * T)
    y = 3 * np.sin(w * T - 0.2)
    st = loop_stats(x, y)
    assert st.gap == pytest.approx(2 * 3 * np.sin(0.2), rel=0.01)
    assert st.range == pytest.approx(6.0, rel=0.01)


def test_no_reversal_no_gap():
    x = np.linspace(0, 10, 1000)
    assert loop_stats(x, 2 * x).gap is None


def test_coupling_ratio_by_hand():
    x = triangle(T, amplitude=100.0, frequency_hz=0.4)
    z = np.zeros_like(x)
    e1 = Experiment("one", T, np.column_stack([x, z]), np.column_stack([0.2 * x, 0.01 * x]))
    e2 = Experiment("two", T, np.column_stack([z, x]), np.column_stack([0.0 * x, 0.1 * x]))
    m = evaluate([("r", Recording(("a", "b"), ("a", "b"), (e1, e2)))])
    # coupling b<-a: range of y_b under U_a (2 µm) over range of y_b under U_b (20 µm)
    assert m.before["coupling"]["b<-a"]["ratio_pct"] == pytest.approx(10.0, rel=0.02)
    assert m.before["coupling"]["a<-b"]["ratio_pct"] == pytest.approx(0.0, abs=1e-9)
    assert m.before["hysteresis"]["a"]["ratio_pct"] == pytest.approx(0.0, abs=1e-9)


def test_table1_before_reproduces_the_paper(ideal_rec):
    m = evaluate([("char", ideal_rec)])
    for axis, (before, _) in PAPER_TABLE_I["hysteresis"].items():
        assert m.before["hysteresis"][axis]["ratio_pct"] == pytest.approx(before, abs=1.5)


@pytest.fixture(scope="module")
def ideal_metrics(ideal_rig, ideal_rec, ideal_fit):
    run = run_log(ideal_fit.params, builtin("paper", ideal_fit.params), ideal_rig, CompensateOptions())
    return evaluate([("char", ideal_rec), ("run", run)])


def test_ideal_rig_after_compensation(ideal_metrics):
    after = ideal_metrics.after["bouc-wen"]
    for v in after["hysteresis"].values():
        assert v["ratio_pct"] < 0.2
    for v in after["coupling"].values():
        assert v["ratio_pct"] < 0.2
    lis = ideal_metrics.tracking["lissajous"]
    for axis in ("x", "y"):
        assert lis["bouc-wen"][axis]["rms_pct"] < 0.2
        assert lis["linear"][axis]["rms_pct"] > 10 * lis["bouc-wen"][axis]["rms_pct"]
    # the baseline keeps its hysteresis
    assert ideal_metrics.after["linear"]["hysteresis"]["x"]["ratio_pct"] > 10
    assert len(ideal_metrics.table1) == 9


def test_noisy_rig_at_least_as_good_as_the_paper(noisy_rig, noisy_rec, noisy_fit):
    run = run_log(noisy_fit.params, builtin("triangles", noisy_fit.params), noisy_rig, CompensateOptions())
    m = evaluate([("char", noisy_rec), ("run", run)])
    for row in m.table1:
        # compared at the paper's printed resolution (0.1 µm)
        assert row["ours_after_at_paper_resolution_pct"] <= row["paper_after_pct"] + 1e-9, row


def test_lab_recording_hysteresis(tmp_path):
    from mbwpipe import BoucWenParams, simulate

    p = BoucWenParams(D=[[0.15]], A=[[0.05]], B=[[0.006]], Gamma=[[0.001]])
    t = np.arange(0, 5, 1e-3)
    u = 150 * np.sin(2 * np.pi * 0.5 * t)
    y = simulate(p, u[:, None])[:, 0]
    pd.DataFrame({"t": t, "u_x": u, "y_x": y}).to_csv(tmp_path / "sine.csv", index=False)
    m = evaluate([("lab", ingest([tmp_path / "sine.csv"]))])
    assert 5 < m.before["hysteresis"]["x"]["ratio_pct"] < 30
    assert m.table1 is None


def test_recording_without_anything_to_evaluate(ideal_rec):
    rec = Recording(ideal_rec.inputs, ideal_rec.outputs, (ideal_rec.experiment("multi_u"),), source="simulated")
    with pytest.raises(InputError, match="without its reference"):
        evaluate([("multi", rec)])


def test_report_puts_the_compensators_side_by_side():
    from mbwpipe.formats.metrics import Metrics
    from mbwpipe.reports import metrics_markdown

    def axes(x, y):
        return {"x": {"rms_um": x, "max_um": x, "ref_range_um": 30.0, "rms_pct": x / 0.3, "max_pct": x / 0.3},
                "y": {"rms_um": y, "max_um": y, "ref_range_um": 0.0, "rms_pct": None, "max_pct": None}}

    tracking = {"lissajous_fast": {"bouc-wen": axes(0.5, 0.0), "linear": axes(1.7, 0.0),
                                   "augmented": axes(0.05, 0.0)}}
    md = metrics_markdown(Metrics(inputs=("x", "y"), outputs=("x", "y"), definitions="", tracking=tracking))
    table = md.split("## Tracking by compensator")[1]
    assert "| reference | axis | linear | bouc-wen | augmented | augmented / bouc-wen |" in table
    assert "| lissajous_fast | x | 5.667 | 1.667 | 0.167 | 0.10 |" in table
    assert "| lissajous_fast | y |" not in table  # the reference does not move on y
