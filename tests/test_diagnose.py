"""diagnose: verdicts on scenarios with known effects, output contract, held-out figures, augmented model."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mbwpipe import BoucWenParams, simulate
from mbwpipe.augmented import simulate_augmented
from mbwpipe.blind import run_trial, score, wilson_interval
from mbwpipe.characterize import characterize
from mbwpipe.cli import app
from mbwpipe.diagnose import VERDICTS, diagnose
from mbwpipe.diagnose.candidates import FORMS
from mbwpipe.errors import InputError
from mbwpipe.formats.gap import gap_document
from mbwpipe.formats.recording import Experiment, Recording
from mbwpipe.formats.rig import load_rig, parse_rig
from mbwpipe.identify import identify
from mbwpipe.ingest import ingest
from mbwpipe.scenario import OPEN_SET, draw, record


SCENARIO4 = pytest.mark.xdist_group("scenario4")  # the tests sharing seed 4's run (conftest.scenario_chain)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, pytest.param(4, marks=SCENARIO4), 6, 0, 2, 11])  # none, creep, dynamics, asymmetry,
#                                                                                    drift, play
def test_verdicts_on_scenarios(seed, scenario_chain):
    c = scenario_chain(seed)
    sc, gap = c.scenario, c.gap
    v = gap.verdict
    expected = "unexplained" if sc.effect in OPEN_SET else sc.effect  # an open-set effect has no known name
    assert v["effect"] == expected, (sc.effect, sc.axes, v)
    if sc.effect in ("creep", "dynamics", "asymmetry", "drift"):
        assert set(v["axes"]) <= {"x", "y", "z"} and set(sc.axes) & set(v["axes"])
        shrink = np.mean([gap.heldout["shrinkage"][a] for a in sc.axes])
        assert shrink > 0.2
    if sc.effect == "none":
        assert c.aug.effects == ()


@SCENARIO4
def test_output_contract(scenario_chain):
    c = scenario_chain(4)
    rec = c.rec
    r = json.loads((c.folder / "gap.json").read_text())
    assert gap_document(c.gap) == r  # what was written is what is read back
    assert r["format"] == "mbwpipe.gap" and r["version"] == 2  # no periodic section: written as version 2
    v = r["verdict"]
    assert v["effect"] in VERDICTS and isinstance(v["axes"], list)
    assert v["effects"][0] == v["effect"] == "creep" and v["forms"]["creep"] in FORMS["creep"]
    assert set(v["effect_axes"]["creep"]) <= set(v["axes"]) and v["effect_axes"]["creep"]
    # the attribution: the effects' shares and the remainder make up the classical excess
    a = r["attribution"]
    assert set(a["shares"]) == set(v["effects"])
    assert sum(a["shares"].values()) + a["remaining_share"] == pytest.approx(1.0)
    assert a["remaining_share"] * a["classical_excess_power_over_noise"] == pytest.approx(
        v["remaining_excess_power_over_noise"])
    h = r["heldout"]
    assert set(h["rms_before_um"]) == set(rec.outputs) == set(h["rms_after_um"])
    assert h["records"] and h["overall"]["rms_before_um"] > h["overall"]["rms_after_um"]
    seg = r["where"]["segments"]
    assert any("hold" in cells for cells in seg.values())
    assert {"rising", "falling", "post-reversal"} <= set(seg["x<-x"])
    assert len(r["where"]["band_rms_um"]["x<-x"]) == len(r["where"]["frequency_bands_hz"])


@SCENARIO4
def test_augmented_model_predicts_what_the_classical_misses(scenario_chain):
    c = scenario_chain(4)  # creep
    sc, rec, params, aug = c.scenario, c.rec, c.params, c.aug
    assert aug.effects and aug.effects[0]["type"] == "creep"
    # a record it has not seen: a new hold experiment of the same rig, another seed
    rig = parse_rig(sc.rig_text)
    fresh = characterize(rig, suite="standard", seed=999).experiment("hold_" + sc.axes[0])
    y_cl = simulate(params, fresh.U)
    y_aug = simulate_augmented(aug.params, aug.effects, fresh.t, fresh.U)
    i = rec.outputs.index(sc.axes[0])

    def rms(y):
        r = fresh.Y[:, i] - y[:, i]
        return np.sqrt(np.mean((r - r.mean()) ** 2))

    assert rms(y_aug) < 0.5 * rms(y_cl)


def test_insufficient_excitation_without_holds_or_fast_records():
    rig = load_rig("pt230_94_noise")
    rec = characterize(rig, suite="paper")
    d = diagnose(rec, identify(rec).params)
    c = d.gap.candidates
    assert c["creep"]["status"] == "insufficient excitation"
    assert c["dynamics"]["status"] == "insufficient excitation"
    assert d.gap.verdict["effect"] == "none"


def test_single_measured_sine(tmp_path):
    # a single-axis actuator on a sine, with creep: no holds, no fast runs, one record
    p = BoucWenParams(D=[[0.15]], A=[[0.05]], B=[[0.006]], Gamma=[[0.001]], inputs=("x",), outputs=("x",))
    t = np.arange(0, 60, 1e-3)
    u = 150 * np.sin(2 * np.pi * 0.2 * t)
    y = simulate(p, u[:, None])[:, 0] + np.random.default_rng(0).normal(0, 0.01, t.size)
    pd.DataFrame({"t": t, "u_x": u, "y_x": y}).to_csv(tmp_path / "sine.csv", index=False)
    rec = ingest([tmp_path / "sine.csv"])
    steps = []
    d = diagnose(rec, identify(rec).params, progress=lambda m, done=None, total=None: steps.append((done, total)))
    # the classical model before the count is known, then each step with those done before it: where, which
    # and each of its 8 candidate forms, the linear gap, the refit, the held-out refits, and one as each of the
    # two held-out parts is done
    assert steps == [(None, None)] + [(i, 15) for i in range(1, 16)]
    h = d.gap.heldout
    assert "last 30 %" in h["split"] and len(h["records"]) == 2
    assert d.gap.verdict["effect"] == "none"  # model = data up to noise
    assert h["rms_before_um"]["x"] == pytest.approx(0.01, rel=0.3)


@pytest.mark.slow
def test_dynamics_dominated_record_is_named_dynamics():
    # a 1x1 device that is a second-order mode (200 Hz, zeta 0.05) and nothing else, on a 5-600 Hz chirp: the
    # classical fit takes the phase lag for a loop that saturates within a volt (B of tenths per volt: hundreds
    # of sub-steps per sample), and the refit's steps into even wilder hysteresis are refused, not waited for
    from scipy import signal

    t = np.arange(20_000) / 1e4
    u = 100 * signal.chirp(t, 5, t[-1], 600)
    w0 = 2 * np.pi * 200.0
    _, y, _ = signal.lsim(signal.TransferFunction([0.1 * w0**2], [1, 2 * 0.05 * w0, w0**2]), u, t)
    y = y + np.random.default_rng(1).normal(0, 0.01, y.size)
    rec = Recording(("x",), ("x",), (Experiment("chirp", t, u[:, None], y[:, None]),), source="lab")
    fit = identify(rec)
    assert fit.fit["transfers"]["x<-x"]["explained"] < 0.5  # the classical model does not explain it
    d = diagnose(rec, fit.params)
    assert "dynamics" in d.gap.verdict["effects"]
    assert d.gap.augmented["refit"]["chi2"] < 0.1 * d.gap.augmented["refit"]["chi2_linear_start"]


@pytest.mark.slow
def test_refit_finds_an_amplifier_lag_the_linear_fit_misses():
    # a 1x1 rig with a 1273 Hz mode behind a 2.5 kHz amplifier: the linear fit of the "two modes and lag" form
    # gives the lag a negative coefficient (a lead, spent on a second mode) and so no lag; the refit must still
    # find it (it started at the bandwidth's upper bound, where the lag has no sensitivity: it stayed at 1e7 Hz,
    # the mode at 1266 Hz with 79 % of the gain, chi2 1.7 per sample)
    from .conftest import rect_rig

    rig = parse_rig(rect_rig(1, 1, seed=3, noise=0.02).text
                    + '\n[[effects]]\ntype = "dynamics"\nmode_hz = 1273.0\namplifier_hz = 2500.0\n')
    rec = characterize(rig, suite="standard")
    d = diagnose(rec, identify(rec).params)
    (dyn,) = [e for e in d.effects if e["type"] == "dynamics"]
    assert dyn["amplifier_hz"] == pytest.approx(2500.0, rel=0.1)
    assert dyn["mode_hz"][0] == pytest.approx(1273.0, rel=0.002)
    refit = d.gap.augmented["refit"]
    assert refit["chi2"] < 1.1 * refit["samples"]  # at the noise floor


def test_linear_core_recovers_a_linear_plant_with_an_offset_per_experiment():
    from mbwpipe.diagnose import linear_core

    rng = np.random.default_rng(3)
    D = np.array([[0.12, 0.01, -0.02], [0.02, 0.09, 0.005]])  # 2 outputs, 3 inputs, µm/V
    exps = []
    for e, offset in enumerate(([0.3, -0.1], [-2.0, 1.5])):
        t = np.arange(500) / 100.0
        U = rng.uniform(-100, 100, (500, 3))
        exps.append(Experiment(f"e{e}", t, U, U @ D.T + np.array(offset)))
    still = np.zeros((100, 3))  # an experiment where nothing moves adds an offset and nothing else
    exps.append(Experiment("rest", np.arange(100) / 100.0, still, np.full((100, 2), 0.7)))
    rec = Recording(("x", "y", "z"), ("x", "y"), tuple(exps), source="lab")
    core = linear_core(rec)
    np.testing.assert_allclose(core.D, D, atol=1e-12)
    assert not (core.A.any() or core.B.any() or core.Gamma.any())
    assert (core.inputs, core.outputs) == (rec.inputs, rec.outputs)
    np.testing.assert_allclose(simulate(core, exps[0].U), exps[0].U @ core.D.T, atol=1e-12)  # the state stays 0


@pytest.mark.slow
def test_a_device_identify_refuses_is_diagnosed_from_a_linear_core(tmp_path):
    # a 1x1 device that is a 300 Hz mode (zeta 0.05) and nothing else, on a 5-500 Hz chirp and a 120 Hz sine:
    # every start of identify ends in a degenerate corner (after 1.5 min: not run here; its error points to
    # diagnose without --params, tests/test_identify.py); diagnose without --params names the dynamics
    from scipy import signal

    from mbwpipe.formats.recording import write_recording

    w0 = 2 * np.pi * 300.0
    mode = signal.TransferFunction([0.1 * w0**2], [1, 2 * 0.05 * w0, w0**2])
    rng = np.random.default_rng(3)
    exps = []
    for name, seconds, drive in (("chirp", 4.0, lambda t: signal.chirp(t, 5, t[-1], 500)),
                                 ("sine", 2.0, lambda t: np.sin(2 * np.pi * 120 * t))):
        t = np.arange(int(seconds * 1e4)) / 1e4
        u = 100 * drive(t)
        y = signal.lsim(mode, u, t)[1] + rng.normal(0, 0.002, t.size)
        exps.append(Experiment(name, t, u[:, None], y[:, None]))
    path = tmp_path / "mode.mcap"
    write_recording(path, Recording(("x",), ("x",), tuple(exps), source="lab"))
    runner = CliRunner()
    res = runner.invoke(app, ["diagnose", str(path), "-o", str(tmp_path / "gap.json"), "-q",
                              "--augmented", str(tmp_path / "aug.json")])
    assert res.exit_code == 0, res.output
    gap = json.loads((tmp_path / "gap.json").read_text())
    assert gap["verdict"]["effects"] == ["dynamics"]
    assert gap["heldout"]["overall"]["shrinkage"] > 0.8
    assert "linear core" in gap["provenance"]["core"] and "params" not in gap["provenance"]
    aug = json.loads((tmp_path / "aug.json").read_text())
    assert "linear core" in aug["provenance"]["classical"]
    assert [e["type"] for e in aug["effects"]] == ["dynamics"]


def test_mismatched_params():
    rec = record(draw(1))
    with pytest.raises(InputError, match="parameters are for"):
        diagnose(rec, BoucWenParams(D=[[0.1]], A=[[0.03]], B=[[0.005]], Gamma=[[0.0]]))


def _trial(seed, hidden, named, shrink=None, excess=None):
    effects = [{"type": t, "variant": "v", "axes": ["x"], "magnitude": {"m": m}} for t, m in hidden]
    lib = {t for t, _ in hidden} - {"play", "sensor"}
    verdict_effects = named or ["none"]
    out = {"seed": seed, "truth": {"effects": effects},
           "verdict": {"effect": verdict_effects[0], "effects": verdict_effects, "axes": ["x"]},
           "exact": set(named) - {"none", "unexplained"} == lib, "heldout_shrinkage": shrink or {}}
    if excess is not None:  # trials read from a blind file without the excess shrinkage have none
        out["heldout_excess_shrinkage"] = excess
    return out


def test_score_by_hand():
    trials = [
        _trial(0, [], []),                                                       # none, right
        _trial(1, [], ["creep"]),                                                # a false alarm
        _trial(2, [("creep", 0.01)], ["creep"], {"creep": 0.8}, {"creep": 0.95}),  # single, exact
        _trial(3, [("play", 0.2)], ["unexplained"], {"play": 0.0}),              # open set alone, exact
        _trial(4, [("creep", 0.02), ("drift", 0.005)], ["creep"], {"creep": 0.6, "drift": 0.1},
               {"creep": 0.75, "drift": 0.2}),                                    # drift missed
        _trial(5, [("asymmetry", 0.05), ("sensor", 0.03)], ["asymmetry", "dynamics"], {"asymmetry": 0.9}),
    ]
    s = score(trials)
    assert s["trials"] == 6 and s["exact_set"] == 3 / 6  # seeds 0, 2 and 3
    assert s["single_effect_exact"] == 1 / 2 and s["n_single_effect"] == 2  # seeds 2 and 5 (sensor is open set)
    assert s["compound_exact"] == 0.0 and s["n_compound"] == 1
    assert s["false_alarms_on_none"] == 0.5 and s["n_none"] == 2
    assert s["open_set_named_known"] == 0.5 and s["n_open_set"] == 2  # seed 5 names dynamics beside the sensor
    pe = s["per_effect"]
    assert pe["creep"] == {"trials": 2, "recall": 1.0, "recall_ci95": wilson_interval(2, 2), "precision": 2 / 3,
                           "precision_ci95": wilson_interval(2, 3), "false_named": 1}
    assert pe["drift"]["recall"] == 0.0 and pe["drift"]["precision"] is None
    assert pe["dynamics"]["trials"] == 0 and pe["dynamics"]["false_named"] == 1
    hs = s["heldout_shrinkage"]
    assert sorted(hs["values"]) == [0.1, 0.6, 0.8, 0.9]  # library effects only
    assert hs["median_per_effect"]["creep"] == 0.7 and hs["median_per_effect"]["dynamics"] is None
    hx = s["heldout_excess_shrinkage"]  # seed 5 has none: left out, not counted as 0
    assert sorted(hx["values"]) == [0.2, 0.75, 0.95] and hx["median"] == 0.75
    assert hx["median_per_effect"]["creep"] == 0.85 and hx["median_per_effect"]["asymmetry"] is None
    assert s["confusion"]["none"]["creep"] == 1 and s["confusion"]["play"]["unexplained"] == 1
    assert s["smallest_detected"]["creep"]["value"] == 0.01 and "drift" not in s["smallest_detected"]


@SCENARIO4
def test_blind_trial_reads_truth_only_after_diagnosis(monkeypatch, scenario_chain):
    import mbwpipe.diagnose
    import mbwpipe.scenario
    from mbwpipe.diagnose import Diagnosis

    chain = scenario_chain(4)
    calls: list[str] = []
    seen: list[Recording] = []

    def spy_diagnose(rec, params, **kw):
        calls.append("diagnose")
        seen.append(rec)
        # the recording the trial hands over is the scenario's: its diagnosis is the chain's (run once a session)
        assert np.array_equal(rec.experiment("hold_x").Y, chain.rec.experiment("hold_x").Y)
        return Diagnosis(gap=chain.gap, params=chain.aug.params, effects=chain.aug.effects)

    def spy_truth(self):
        calls.append("truth")
        return real_truth(self)

    real_truth = mbwpipe.scenario.Scenario.truth
    monkeypatch.setattr(mbwpipe.diagnose, "diagnose", spy_diagnose)
    monkeypatch.setattr(mbwpipe.scenario.Scenario, "truth", spy_truth)
    tr = run_trial(4)
    assert calls == ["diagnose", "truth"]  # the truth is read once, after the diagnosis
    # the diagnoser saw a recording without the rig file or any trace of the effect
    assert seen[0].rig_config is None and "creep" not in json.dumps(seen[0].provenance)
    assert [e["type"] for e in tr["truth"]["effects"]] == ["creep"] and tr["exact"]


@pytest.mark.slow
def test_blind_on_the_command_line_is_byte_reproducible_and_reads_back(tmp_path):
    from mbwpipe.blind import blind
    from mbwpipe.formats.blind import read_blind, write_blind

    # trial 14 of the compound campaign: nothing withheld (the cheapest trial; refits are reproducible by
    # test_refit's own check)
    res = CliRunner().invoke(app, ["blind", "--trials", "1", "--start", "14", "--jobs", "1", "-o",
                                   str(tmp_path / "b.json"), "--report", str(tmp_path / "b.md"), "-q"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "b.json").read_text())["score"]["trials"] == 1
    assert "Confusion matrix" in (tmp_path / "b.md").read_text()
    # the same trial run again, in this process: the same bytes
    again = blind(1, start=14, jobs=1)
    write_blind(tmp_path / "again.json", again)
    assert (tmp_path / "again.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert read_blind(tmp_path / "b.json") == again


def test_excess_over_the_noise_floor():
    from mbwpipe.diagnose.heldout import excess_over_noise, shrinkage

    # a gap of 0.024 um RMS over a 0.020 um noise floor, predicted perfectly (the RMS falls to the floor): the RMS
    # shrinks by 17 %, the excess over the noise by 100 %
    before, after, noise = np.array([0.024, 0.015]), np.array([0.020, 0.015]), np.array([0.020, 0.020])
    eb, ea = excess_over_noise(before, noise), excess_over_noise(after, noise)
    np.testing.assert_allclose(eb, [np.sqrt(0.024**2 - 0.020**2), 0.0])  # below the floor: no excess
    np.testing.assert_allclose(ea, [0.0, 0.0])
    assert shrinkage(after[0], before[0]) == pytest.approx(1 / 6)
    assert shrinkage(ea[0], eb[0]) == 1.0 and shrinkage(ea[1], eb[1]) == 0.0  # nothing before: 0


@SCENARIO4
def test_heldout_excess_is_the_rms_beyond_the_noise_floor(scenario_chain):
    h = scenario_chain(4).gap.heldout
    for ax in h["rms_before_um"]:
        for when in ("before", "after"):
            rms, noise = h[f"rms_{when}_um"][ax], h["noise_floor_um"][ax]
            assert h[f"excess_{when}_um"][ax] == pytest.approx(np.sqrt(max(rms**2 - noise**2, 0.0)))
        if h["excess_before_um"][ax] > 0 and h["rms_after_um"][ax] <= h["rms_before_um"][ax]:
            # the excess shrinks at least as much as the RMS (the noise is in both)
            assert h["excess_shrinkage"][ax] >= h["shrinkage"][ax] - 1e-12
    # creep on scenario 4's axes: most of the gap beyond the noise is closed
    assert h["overall"]["excess_shrinkage"] > h["overall"]["shrinkage"] > 0.5


@pytest.mark.slow
@SCENARIO4
def test_cli_diagnose(tmp_path, scenario_chain):
    c = scenario_chain(4)
    d = c.folder
    assert "verdict creep" in c.diagnose.stdout
    assert c.aug.effects[0]["type"] == "creep"
    assert "# mbwpipe diagnosis" in (d / "gap.md").read_text()
    assert c.gap.provenance["params"] == "p.json"
    bad = CliRunner().invoke(app, ["diagnose", str(d / "r.mcap"), "--params", str(d / "r.mcap"), "-o",
                                   str(tmp_path / "g2.json")])
    assert bad.exit_code != 0 and "Traceback" not in bad.output and not (tmp_path / "g2.json").exists()


@pytest.mark.slow
@pytest.mark.xdist_group("realistic")  # shares the realistic fixtures with tests/test_effects.py
def test_augmented_compensator_beats_the_classical_on_the_realistic_rig(realistic_rig, realistic_rec, realistic_fit):
    from mbwpipe.compensate import CompensateOptions, run_log
    from mbwpipe.evaluate import evaluate
    from mbwpipe.references import builtin

    rig, rec, params = realistic_rig, realistic_rec, realistic_fit.params
    d = diagnose(rec, params)
    assert {e["type"] for e in d.effects} & {"creep", "asymmetry"}
    refs = builtin("paper", params) + builtin("fast", params)
    classical = run_log(params, refs, rig, CompensateOptions(), baseline=None)
    augmented = run_log(d.params, refs, rig, CompensateOptions(compensator="augmented", effects=d.effects),
                        baseline=None)
    # the rig filters its hysteresis core only by the modes (dynamics first in its file): diagnose says so
    assert d.gap.augmented["refit"]["modes"].startswith("on the core only")
    assert [e["type"] for e in d.effects][0] == "dynamics"
    m = evaluate([("char", rec), ("classical", classical), ("augmented", augmented)])
    for axis in ("x", "y", "z"):
        assert m.after["augmented"]["hysteresis"][axis]["ratio_pct"] < \
            0.7 * m.after["bouc-wen"]["hysteresis"][axis]["ratio_pct"]
    worst = lambda c: max(v["ratio_pct"] for v in m.after[c]["coupling"].values())
    assert worst("augmented") < worst("bouc-wen")
    lis = m.tracking["lissajous"]
    for axis in ("x", "y"):
        assert lis["augmented"][axis]["rms_pct"] < 0.5 * lis["bouc-wen"][axis]["rms_pct"]
    # at scan rates: within 0.3 % of range and a third of the classical error
    for name in ("lissajous_fast", "raster_fast"):
        fast_run = m.tracking[name]
        assert fast_run["augmented"]["x"]["rms_pct"] < 0.3
        assert fast_run["augmented"]["x"]["rms_pct"] < fast_run["bouc-wen"]["x"]["rms_pct"] / 3


def test_augmented_compensator_needs_effects(ideal_rig):
    from mbwpipe.compensate import CompensateOptions, feedforward

    with pytest.raises(InputError, match="needs a parameter file with effects"):
        feedforward(ideal_rig.params, np.arange(10.0), np.zeros((10, 3)), CompensateOptions(compensator="augmented"))


@pytest.mark.slow
@pytest.mark.parametrize("n,k", [(3, 2), (2, 3)])
def test_rectangular_systems(n, k):
    from .conftest import rect_rig

    rig = parse_rig(rect_rig(n, k, seed=3, noise=0.02).text + '\n[[effects]]\ntype = "creep"\ngain_per_decade = 0.01\n')
    rec = characterize(rig, suite="standard")
    d = diagnose(rec, identify(rec).params)
    assert d.gap.verdict["effect"] == "creep"
    assert d.gap.heldout["overall"]["shrinkage"] > 0.5
