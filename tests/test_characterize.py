"""characterize: the protocol and the recording it writes."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from mbwpipe.characterize import characterize
from mbwpipe.cli import app
from mbwpipe.dynamics import DynamicModel, simulate_dynamic
from mbwpipe.errors import InputError
from mbwpipe.formats.params import save_params
from mbwpipe.formats.recording import read_recording, write_recording
from mbwpipe.protocols import get_suite


def test_paper_protocol(ideal_rec):
    names = [e.name for e in ideal_rec.experiments]
    assert names == ["major_x", "major_y", "major_z", "minor_x", "minor_y", "minor_z", "multi_u"]
    assert ideal_rec.source == "simulated" and ideal_rec.rig_config
    for e in ideal_rec.experiments:
        assert e.sample_rate_hz == pytest.approx(1e4)
    major = ideal_rec.experiment("major_y")
    assert major.excited == ("y",) and major.duration_s == pytest.approx(7.5)
    u = major.U[:, 1]
    assert u[0] == 0.0 and u[1] > 0  # starts at 0 V going up
    assert u.max() == pytest.approx(200.0) and u.min() == pytest.approx(-200.0)
    assert np.all(major.U[:, [0, 2]] == 0.0)
    assert ideal_rec.experiment("minor_z").U[:, 2].max() == pytest.approx(100.0)
    multi = ideal_rec.experiment("multi_u")
    assert multi.excited == ("x", "y", "z") and multi.duration_s == pytest.approx(10.0)
    np.testing.assert_allclose(multi.U[2500], 150 * np.sin(2 * np.pi * np.array([0.4, 0.3, 0.5]) * 0.25))


def test_paper_strokes(ideal_rec):
    # the paper measured ~55 µm (x), ~56 µm (y), ~6 µm (z) peak to peak at ±200 V (Table I)
    ptp = {e.name: np.ptp(e.Y, axis=0) for e in ideal_rec.experiments}
    assert ptp["major_x"][0] == pytest.approx(55.0, rel=0.03)
    assert ptp["major_y"][1] == pytest.approx(56.0, rel=0.03)
    assert ptp["major_z"][2] == pytest.approx(6.0, rel=0.1)


def test_same_seed_same_bytes(tmp_path, noisy_rig):
    write_recording(tmp_path / "a.mcap", characterize(noisy_rig, seed=3))
    write_recording(tmp_path / "b.mcap", characterize(noisy_rig, seed=3))
    write_recording(tmp_path / "c.mcap", characterize(noisy_rig, seed=4))
    a, b, c = ((tmp_path / f"{x}.mcap").read_bytes() for x in "abc")
    assert a == b and a != c
    assert read_recording(tmp_path / "a.mcap").seed == 3


def test_unknown_suite():
    with pytest.raises(InputError, match="unknown suite"):
        get_suite("nope", ("x",))


def test_one_input_rig_has_no_multi_experiment():
    assert [s.name for s in get_suite("paper", ("x",))] == ["major_x", "minor_x"]


# ---- a rig with a dynamic model, through the command line --------------------------------------------------------


def modes_model(hysteresis, modes_hz, *, damping=0.05, fs=1e4):
    """A cascade: the hysteresis drives one mode of unit DC gain per output (zero-order hold at ``fs``)."""
    from scipy.linalg import expm

    n = len(modes_hz)
    A, B_w, C = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, n)), np.zeros((n, 2 * n))
    for i, f in enumerate(modes_hz):
        w = 2 * np.pi * f
        M = np.zeros((3, 3))
        M[:2, :2] = [[0.0, w], [-w, -2 * damping * w]]  # states: displacement, rate / w
        M[1, 2] = w
        E = expm(M / fs)
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2], B_w[2 * i:2 * i + 2, i] = E[:2, :2], E[:2, 2]
        C[i, 2 * i] = 1.0
    k = hysteresis.n_inputs
    return DynamicModel(hysteresis=hysteresis, A=A, B_u=np.zeros((2 * n, k)), B_w=B_w, C=C, D_u=np.zeros((n, k)),
                        D_w=np.zeros((n, n)), C_z=np.zeros((k, 2 * n)), D_zu=np.eye(k), sample_time_s=1 / fs,
                        inputs=hysteresis.inputs, outputs=hysteresis.outputs)


def test_cli_characterizes_a_dynamic_rig_with_the_orthogonal_multisines(tmp_path, ideal_rig):
    model = modes_model(ideal_rig.params, (1000.0, 1150.0, 2000.0))
    save_params(tmp_path / "modes.json", model)
    (tmp_path / "rig.toml").write_text('format = "mbwpipe.rig"\nversion = 1\nname = "modes"\n'
                                       '[model]\nparams = "modes.json"\n')
    out = tmp_path / "rec.mcap"
    res = CliRunner().invoke(app, ["characterize", "--rig", str(tmp_path / "rig.toml"), "--suite",
                                   "orthogonal_multisine", "-q", "-o", str(out)])
    assert res.exit_code == 0, res.output
    rec = read_recording(out)
    assert [e.name for e in rec.experiments][:7] == [f"ms_10_r{i}" for i in range(1, 7)] + ["ms_20_r1"]
    assert len(rec.experiments) == 18 and rec.provenance["rig_model"]["params"] == "modes.json"
    for e in rec.experiments:
        assert e.kind == "periodic" and e.period_samples == 4096 and e.info["n_periods"] == 3
        assert e.U.shape == (12288, 3) and np.array_equal(e.U[:4096], e.U[4096:8192])  # exactly periodic
        np.testing.assert_array_equal(e.Y, simulate_dynamic(model, e.U))  # noise-free: the model, bit for bit
    # the modes are in the outputs: the 40 V RMS records ring where the hysteresis alone would not
    e = rec.experiment("ms_40_r1")
    static = simulate_dynamic(DynamicModel.static(ideal_rig.params), e.U)
    assert np.abs(e.Y - static).max() > 1.0


def test_cli_refuses_a_rig_whose_rate_is_not_its_model_s(tmp_path, ideal_rig):
    save_params(tmp_path / "modes.json", modes_model(ideal_rig.params, (1000.0, 1150.0, 2000.0)))
    (tmp_path / "rig.toml").write_text('format = "mbwpipe.rig"\nversion = 1\nsample_rate_hz = 20000.0\n'
                                       '[model]\nparams = "modes.json"\n')
    out = tmp_path / "rec.mcap"
    res = CliRunner().invoke(app, ["characterize", "--rig", str(tmp_path / "rig.toml"), "-q", "-o", str(out)])
    assert res.exit_code == 3 and not out.exists()
    assert res.stderr.strip().splitlines() == [
        f"mbwpipe characterize: error: {tmp_path / 'rig.toml'}: sample_rate_hz = 20000 Hz, but the dynamic model's "
        "sample time is 0.0001 s (10000 Hz): they must agree"]
    # a suite with experiments at another rate (the standard suite's holds at 1 kHz) is refused too
    (tmp_path / "rig.toml").write_text('format = "mbwpipe.rig"\nversion = 1\n[model]\nparams = "modes.json"\n')
    res = CliRunner().invoke(app, ["characterize", "--rig", str(tmp_path / "rig.toml"), "--suite", "standard",
                                   "-q", "-o", str(out)])
    assert res.exit_code == 2 and not out.exists() and "experiment hold_x of suite standard runs at 1000 Hz" in res.stderr
