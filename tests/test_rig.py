"""Rig configuration files and the simulated rig."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mbwpipe import simulate
from mbwpipe._io import sha256_file
from mbwpipe.dynamics import simulate_dynamic
from mbwpipe.effects import apply_inputs, apply_outputs
from mbwpipe.errors import FormatError, InputError
from mbwpipe.formats.params import save_params
from mbwpipe.formats.rig import builtin_rigs, load_rig, parse_rig
from mbwpipe.rig import SimulatedRig

PAPER_D = [[0.1663, 0.0054, -0.0345], [-0.0048, 0.1803, -0.0259], [0.0164, -0.0360, 0.0310]]


def test_builtin_rigs_hold_the_paper_model():
    assert {"pt230_94", "pt230_94_noise", "pt230_94_ideal"} <= set(builtin_rigs())
    rig = load_rig()
    assert rig.name == "pt230.94" and rig.inputs == ("x", "y", "z")
    np.testing.assert_array_equal(rig.params.D, PAPER_D)
    assert rig.params.Gamma[2, 2] == -0.0003 and rig.params.B[0, 0] == 0.0073
    np.testing.assert_array_equal(rig.limit_v, [250.0] * 3)
    assert rig.sample_rate_hz == 10000.0
    assert np.all(load_rig("pt230_94_ideal").noise_rms_um == 0.0)
    assert np.all(rig.noise_rms_um == 0.02)


def test_rig_by_path(tmp_path):
    text = load_rig("pt230_94_ideal").text
    p = tmp_path / "mine.toml"
    p.write_text(text)
    assert load_rig(p).name == "pt230.94-ideal"
    assert load_rig(str(p)).text == text


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.replace('format = "mbwpipe.rig"', 'format = "other"'), "not an mbwpipe.rig"),
        (lambda s: s.replace("version = 1", "version = 7"), "newer"),
        (lambda s: s.replace("[model]", "[modelx]"), r"unknown key modelx \(did you mean model\?\)"),
        (lambda s: s.replace('name = "', 'nmae = "'), r"unknown key nmae \(did you mean name\?\)"),
        (lambda s: s.replace("noise_rms_um", "noise_rsm_um"), r"sensor.noise_rsm_um \(did you mean sensor.noise_rms_um"),
        (lambda s: s.replace("[sensor]", "[sensor]\ngain = 2.0"), "unknown key sensor.gain"),
        (lambda s: s.replace("[amplifier]", "[amplifier]\nlimit = 100.0"), "did you mean amplifier.limit_v"),
        (lambda s: s.replace("limit_v = 250.0", "limit_v = -1.0"), "positive"),
        (lambda s: s + "\n[[effects]]\ntype = 'warp'\n", None),
        (lambda s: s.replace("inputs = [", "inputs = [[").replace('"z"]\noutputs', '"z"]]\noutputs'), None),
        (lambda s: s + "\nthis is not toml", "TOML"),
    ],
)
def test_bad_rig_files(edit, message):
    text = edit(load_rig("pt230_94_ideal").text)
    if message is None:
        with pytest.raises((FormatError, InputError)):
            SimulatedRig(parse_rig(text))
    else:
        with pytest.raises(FormatError, match=message):
            parse_rig(text)


def test_unknown_rig_name():
    with pytest.raises(FormatError, match="built-in"):
        load_rig("no_such_rig")


def test_ideal_rig_is_the_model(ideal_rig):
    t = np.arange(1000) / 1e4
    U = np.column_stack([np.linspace(0, 150, 1000), np.zeros(1000), np.linspace(0, -50, 1000)])
    run = SimulatedRig(ideal_rig).run(t, U, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(run.Y, simulate(ideal_rig.params, U))
    assert run.n_saturated == 0


def test_noise_and_seed(noisy_rig):
    t = np.arange(20000) / 1e4
    U = np.zeros((20000, 3))
    rig = SimulatedRig(noisy_rig)
    a = rig.run(t, U, rng=np.random.default_rng(1)).Y
    b = rig.run(t, U, rng=np.random.default_rng(1)).Y
    c = rig.run(t, U, rng=np.random.default_rng(2)).Y
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_allclose(a.std(axis=0), 0.02, rtol=0.05)


def test_amplifier_saturates(ideal_rig):
    t = np.arange(3) / 1e4
    U = np.array([[0.0, 0, 0], [300.0, 0, 0], [0, -400.0, 0]])
    run = SimulatedRig(ideal_rig).run(t, U, rng=np.random.default_rng(0))
    assert run.n_saturated == 2
    assert np.abs(run.U).max() == 250.0


def test_quantisation():
    text = load_rig("pt230_94_ideal").text.replace("quantum_um = 0.0", "quantum_um = 0.04")
    rig = SimulatedRig(parse_rig(text))
    t = np.arange(500) / 1e4
    U = np.column_stack([np.linspace(0, 100, 500), np.zeros(500), np.zeros(500)])
    Y = rig.run(t, U, rng=np.random.default_rng(0)).Y
    np.testing.assert_allclose(Y / 0.04, np.round(Y / 0.04), atol=1e-9)


# ---- a rig with a dynamic model ---------------------------------------------------------------------------------

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"


def mode_rig_text(**replace: str) -> str:
    """The documentation's one-axis rig with a 1 kHz mode (a cascade, 2 states), with some lines replaced."""
    text = (EXAMPLES / "one_axis_mode.toml").read_text(encoding="utf-8")
    for old, new in replace.items():
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text


def test_a_dynamic_rig_inline_or_from_a_parameter_file(tmp_path):
    inline = load_rig(EXAMPLES / "one_axis_mode.toml")
    model = inline.model
    assert model.structure == "cascade" and model.order == 2 and model.sample_time_s == pytest.approx(1e-4)
    assert inline.inputs == inline.outputs == ("x",) and inline.model_source == {}
    np.testing.assert_allclose(inline.gain_um_per_v, [[0.1663]], rtol=1e-9)  # the mode has unit DC gain
    (tmp_path / "models").mkdir()
    save_params(tmp_path / "models" / "mode.json", model)
    (tmp_path / "rig.toml").write_text('format = "mbwpipe.rig"\nversion = 1\nname = "from-file"\n'
                                       '[model]\nparams = "models/mode.json"\n')
    from_file = load_rig(tmp_path / "rig.toml")  # the path is taken from the rig file's folder, not the cwd
    assert from_file.model == model and from_file.sample_rate_hz == 1e4  # the rate from the model's sample time
    assert from_file.model_source == {"params": "models/mode.json",
                                      "sha256": sha256_file(tmp_path / "models" / "mode.json")}
    # a static (format 1) parameter file is a static rig
    save_params(tmp_path / "static.json", inline.params)
    (tmp_path / "static.toml").write_text('format = "mbwpipe.rig"\nversion = 1\ninputs = ["x"]\noutputs = ["x"]\n'
                                          '[model]\nparams = "static.json"\n')
    static = load_rig(tmp_path / "static.toml")
    assert static.model is None and static.params == inline.params and static.sample_rate_hz == 1e4


def test_a_dynamic_rig_runs_its_model_then_the_effects_and_the_sensor():
    cfg = parse_rig(mode_rig_text())
    t = np.arange(2000) / 1e4
    U = (300.0 * np.sin(2 * np.pi * 40.0 * t))[:, None]  # clamped at 250 V
    run = SimulatedRig(cfg).run(t, U, rng=np.random.default_rng(0))
    assert run.n_saturated > 0 and run.U.max() == 250.0
    np.testing.assert_array_equal(run.Y, simulate_dynamic(cfg.model, run.U))
    # the amplifier's bandwidth (an input stage) before the model, drift (an output stage) and noise after it
    tables = '\n[[effects]]\ntype = "dynamics"\nmode_hz = 0.0\namplifier_hz = 3000.0\n' \
             '\n[[effects]]\ntype = "drift"\nsigned = true\n'
    noisy = parse_rig(mode_rig_text(**{"[amplifier]": "[sensor]\nnoise_rms_um = 0.01\n\n[amplifier]"}) + tables)
    rig = SimulatedRig(noisy)
    got = rig.run(t, U, rng=np.random.default_rng(1)).Y
    rng = np.random.default_rng(1)
    U_core = apply_inputs(rig.effects, t, run.U, rng)
    Y = apply_outputs(rig.effects, t, U_core, simulate_dynamic(noisy.model, U_core), rng)
    np.testing.assert_array_equal(got, Y + rng.standard_normal(Y.shape) * 0.01)
    assert not np.array_equal(U_core, run.U)
    with pytest.raises(InputError, match="runs at 10000 Hz only"):
        rig.run(np.arange(100) / 1e3, np.zeros((100, 1)), rng=np.random.default_rng(0))


@pytest.mark.parametrize("replace, message", [
    ({"sample_rate_hz = 10000.0": "sample_rate_hz = 5000.0", "[dynamics]": "[dynamics]\nsample_time_s = 1e-4"},
     "sample_rate_hz = 5000 Hz, but the dynamic model's sample time is 0.0001 s"),
    ({"[dynamics]": "[dynamics]\nsample_time_s = 2e-4"}, "must agree"),
    ({"[dynamics]": "[dynamics]\nD_zuu = [[1.0]]"}, r"unknown key dynamics.D_zuu \(did you mean dynamics.D_zu\?\)"),
    ({"C = [[1.0, 0.0]]": ""}, r"\[dynamics\] lacks C"),
    ({"C = [[1.0, 0.0]]": "C = [[1.0]]"}, r"\[dynamics\]: C has shape"),
    ({"[[0.8129286046, 0.5697027444], [-0.5697027444, 0.7559583301]]": "[[1.01, 0.0], [0.0, 0.5]]"}, "not stable"),
    ({"D = [[0.1663]]": 'params = "x.json"\nD = [[0.1663]]'}, "takes the whole model from its file"),
])
def test_dynamic_rig_files_refused_in_one_line(replace, message):
    with pytest.raises(FormatError, match=message) as info:
        parse_rig(mode_rig_text(**replace), origin="mode.toml")
    assert "\n" not in str(info.value) and str(info.value).startswith("mode.toml: ")


def test_a_parameter_file_must_name_the_rig_s_channels(tmp_path):
    save_params(tmp_path / "mode.json", load_rig(EXAMPLES / "one_axis_mode.toml").model)
    (tmp_path / "rig.toml").write_text('format = "mbwpipe.rig"\nversion = 1\ninputs = ["u"]\n'
                                       '[model]\nparams = "mode.json"\n')
    with pytest.raises(FormatError, match=r"inputs \['u'\] are not the model's \['x'\]"):
        load_rig(tmp_path / "rig.toml")
    (tmp_path / "rig.toml").write_text('format = "mbwpipe.rig"\nversion = 1\n[model]\nparams = "none.json"\n')
    with pytest.raises(FormatError, match="none.json"):
        load_rig(tmp_path / "rig.toml")
