"""The command line, end to end through typer's CliRunner."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mbwpipe import __version__, load_params
from mbwpipe.cli import app
from mbwpipe.formats import recording as fmt
from mbwpipe.formats.recording import read_recording, write_recording

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_clean_error(res, *fragments):
    assert res.exit_code != 0
    assert "Traceback" not in res.output, res.output  # both checked, whatever the exception
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("mbwpipe ")]
    assert len(errors) == 1 and lines[-1] == errors[0], res.stderr  # progress lines may come before
    for f in fragments:
        assert f in errors[0], errors[0]


def test_version_and_help():
    assert run("--version").stdout.strip() == f"mbwpipe {__version__}"
    res = run("--help")
    assert res.exit_code == 0
    for cmd in ("characterize", "ingest", "identify"):
        assert cmd in res.stdout
    assert run().exit_code == 2  # no command: help and a usage exit


def test_python_m_mbwpipe_runs_the_command_line():
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "mbwpipe", "--version"], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == f"mbwpipe {__version__}", res.stderr
    res = subprocess.run([sys.executable, "-m", "mbwpipe", "identify", "--nope"], capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.startswith("mbwpipe identify: error:"), res.stderr


def test_command_help_is_formatted_without_parsing(tmp_path):
    # `COMMAND ... --help` prints the command's help however the rest of the line looks (as click does) ...
    for args in (("compensate", "--help"), ("compensate", "nope.json", "--help"), ("blind", "--trials", "3", "--help")):
        res = run(*args)
        assert res.exit_code == 0, res.output
        assert res.stdout.startswith(f"Usage: mbwpipe {args[0]} "), res.stdout
        assert "--quiet" in res.stdout or args[0] == "compensate"
    # ... but a --help that is another option's value, or after --, is not a help request
    res = run("evaluate", tmp_path / "missing.mcap", "-o", "--help")
    assert "Usage:" not in res.stdout
    assert_clean_error(res, "missing.mcap")
    assert not (tmp_path / "--help").exists()
    res = run("nosuch", "--help")
    assert res.exit_code == 2 and "No such command" in res.stderr


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    d = tmp_path_factory.mktemp("chain")
    res = run("characterize", "--rig", "pt230_94_ideal", "-o", d / "rec.mcap", "-q")
    assert res.exit_code == 0, res.output
    res = run("identify", d / "rec.mcap", "-o", d / "params.json", "-q")
    assert res.exit_code == 0, res.output
    return d


def test_characterize_identify_chain(chain, ideal_rig):
    rec = read_recording(chain / "rec.mcap")
    assert len(rec.experiments) == 7 and rec.provenance["rig"] == "pt230.94-ideal"
    p = load_params(chain / "params.json")
    np.testing.assert_allclose(np.diag(p.D), np.diag(ideal_rig.params.D), rtol=0.01)
    body = json.loads((chain / "params.json").read_text())
    assert body["format"] == "mbwpipe.params" and body["version"] == 1
    assert body["units"]["B"] == "1/V"
    prov = body["provenance"]
    assert len(prov["recording_sha256"]) == 64 and "multi_u" in prov["experiments_used"]
    assert body["identifiability"]["rank"] == 36


def test_identify_is_deterministic(chain, tmp_path):
    assert run("identify", chain / "rec.mcap", "-o", tmp_path / "p2.json", "-q").exit_code == 0
    assert (tmp_path / "p2.json").read_bytes() == (chain / "params.json").read_bytes()


def test_characterize_seed_determinism(tmp_path):
    for name in ("a", "b"):
        assert run("characterize", "--seed", 5, "-o", tmp_path / f"{name}.mcap", "-q").exit_code == 0
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_ingest_then_identify_siso_lab_data(tmp_path, ideal_rig):
    # a single-axis actuator measured on a sine, in nm, without time column
    from mbwpipe import BoucWenParams, simulate

    p = BoucWenParams(D=[[0.15]], A=[[0.05]], B=[[0.006]], Gamma=[[0.001]])
    t = np.arange(40_000) / 1e4
    u = 180 * np.sin(2 * np.pi * 1.0 * t)
    y = simulate(p, u[:, None])[:, 0] + np.random.default_rng(0).normal(0, 0.01, t.size)
    pd.DataFrame({"volts": u, "disp_nm": y * 1e3}).to_csv(tmp_path / "sine.csv", index=False)
    res = run("ingest", tmp_path / "sine.csv", "-o", tmp_path / "lab.mcap", "--map", "volts=u_x",
              "--map", "disp_nm=y_x", "--output-unit", "nm", "--sample-rate", 1e4, "-q")
    assert res.exit_code == 0, res.output
    rec = read_recording(tmp_path / "lab.mcap")
    assert rec.source == "lab" and rec.inputs == ("x",)
    res = run("identify", tmp_path / "lab.mcap", "-o", tmp_path / "p.json", "-q")
    assert res.exit_code == 0, res.output
    got = load_params(tmp_path / "p.json")
    np.testing.assert_allclose([got.D[0, 0], got.A[0, 0], got.B[0, 0], got.Gamma[0, 0]],
                               [0.15, 0.05, 0.006, 0.001], rtol=0.03)


def test_missing_and_corrupt_files(tmp_path, chain):
    assert_clean_error(run("identify", tmp_path / "none.mcap", "-o", tmp_path / "p.json"), "no such recording")
    (tmp_path / "trunc.mcap").write_bytes((chain / "rec.mcap").read_bytes()[:20_000])
    assert_clean_error(run("identify", tmp_path / "trunc.mcap", "-o", tmp_path / "p.json"), "truncated")
    (tmp_path / "junk.mcap").write_text("junk")
    assert_clean_error(run("identify", tmp_path / "junk.mcap", "-o", tmp_path / "p.json"), "corrupt")
    assert_clean_error(run("characterize", "--rig", tmp_path / "nope.toml", "-o", tmp_path / "r.mcap"), "no such rig")
    assert not any(p.name in ("p.json", "r.mcap") for p in tmp_path.iterdir())


def test_misspelt_rig_keys_are_format_errors_wherever_they_stand(tmp_path):
    from importlib import resources

    text = (resources.files("mbwpipe") / "rigs" / "pt230_94.toml").read_text(encoding="utf-8")
    for typo, right in (("limit_v = 250.0", "amplifier.limit_v"), ("mode_hz = [1000.0", "mode_hz")):
        (tmp_path / "typo.toml").write_text(text.replace(typo, typo.replace(" =", "s =", 1), 1))
        res = run("characterize", "--rig", tmp_path / "typo.toml", "-o", tmp_path / "r.mcap")
        assert res.exit_code == 3, res.output
        assert_clean_error(res, f"(did you mean {right}?)")
        assert not (tmp_path / "r.mcap").exists()


def test_newer_recording_version(tmp_path, chain, monkeypatch):
    rec = read_recording(chain / "rec.mcap")
    monkeypatch.setattr(fmt, "FORMAT_VERSION", 2)
    write_recording(tmp_path / "v2.mcap", rec)
    monkeypatch.setattr(fmt, "FORMAT_VERSION", 1)
    assert_clean_error(run("identify", tmp_path / "v2.mcap", "-o", tmp_path / "p.json"), "newer", "upgrade")
    assert not (tmp_path / "p.json").exists()


def test_bad_csv_ingest(tmp_path):
    pd.DataFrame({"t": [0.0, 1.0, 0.5], "u_x": [0, 1, 2], "y_x": [0, 1, 2]}).to_csv(tmp_path / "a.csv", index=False)
    assert_clean_error(run("ingest", tmp_path / "a.csv", "-o", tmp_path / "r.mcap"), "not strictly increasing")
    pd.DataFrame({"t": [0.0, 1.0, 2.0], "u_x": [0, 1, 2]}).to_csv(tmp_path / "b.csv", index=False)
    assert_clean_error(run("ingest", tmp_path / "b.csv", "-o", tmp_path / "r.mcap"), "no output columns")
    pd.DataFrame({"t": [0.0, 1.0, 2.0], "u_x": [0, np.nan, 2], "y_x": [0, 1, 2]}).to_csv(tmp_path / "c.csv",
                                                                                        index=False)
    assert_clean_error(run("ingest", tmp_path / "c.csv", "-o", tmp_path / "r.mcap"), "NaN")
    assert_clean_error(run("ingest", tmp_path / "a.csv", "-o", tmp_path / "r.mcap", "--map", "oops"), "OLD=NEW")
    assert not (tmp_path / "r.mcap").exists()


def test_one_by_one_recording_given_three_inputs(tmp_path):
    pd.DataFrame({"t": np.arange(100) / 1e3, "u_x": np.linspace(0, 100, 100),
                  "y_x": np.linspace(0, 10, 100)}).to_csv(tmp_path / "s.csv", index=False)
    assert run("ingest", tmp_path / "s.csv", "-o", tmp_path / "r.mcap", "-q").exit_code == 0
    res = run("identify", tmp_path / "r.mcap", "-o", tmp_path / "p.json", "--inputs", "x,y,z")
    assert_clean_error(res, "1 inputs in the recording, 3 requested")
    assert not (tmp_path / "p.json").exists()


def test_identification_that_cannot_converge(tmp_path):
    pd.DataFrame({"t": np.arange(1000) / 1e3, "u_x": 100 * np.sin(np.arange(1000) / 50),
                  "y_x": np.zeros(1000)}).to_csv(tmp_path / "flat.csv", index=False)
    assert run("ingest", tmp_path / "flat.csv", "-o", tmp_path / "r.mcap", "-q").exit_code == 0
    res = run("identify", tmp_path / "r.mcap", "-o", tmp_path / "p.json")
    assert_clean_error(res, "identify")
    assert not (tmp_path / "p.json").exists()


def test_inputs_are_never_touched(chain):
    before = (chain / "rec.mcap").read_bytes()
    res = run("identify", chain / "rec.mcap", "-o", chain / "rec.mcap")
    assert_clean_error(res, "also an input")
    assert (chain / "rec.mcap").read_bytes() == before


def test_compensate_evaluate_chain(chain):
    res = run("compensate", chain / "params.json", "--rig", "pt230_94_ideal", "-o", chain / "run.mcap", "-q")
    assert res.exit_code == 0, res.output
    run_rec = read_recording(chain / "run.mcap")
    names = {e.name for e in run_rec.experiments}
    assert {"tri_x", "tri_y", "tri_z", "lissajous", "lissajous.linear"} <= names
    assert all(e.R is not None for e in run_rec.experiments)
    res = run("evaluate", chain / "rec.mcap", chain / "run.mcap", "-o", chain / "metrics.json",
              "--report", chain / "report.md", "-q")
    assert res.exit_code == 0, res.output
    m = json.loads((chain / "metrics.json").read_text())
    assert m["format"] == "mbwpipe.metrics" and m["version"] == 1
    assert len(m["recordings"]) == 2 and len(m["table1"]) == 9
    assert m["tracking"]["lissajous"]["bouc-wen"]["x"]["rms_pct"] < 0.2
    md = (chain / "report.md").read_text()
    assert "## Table I" in md and "| hysteresis | x | 17.2 |" in md


def test_export_commands(chain, tmp_path, ideal_rig):
    ref = tmp_path / "scan.csv"
    t = np.arange(2000) / 1e4
    pd.DataFrame({"t": t, "y_x": 5 * np.sin(2 * np.pi * 5 * t), "y_y": 0 * t, "y_z": 0 * t}).to_csv(ref, index=False)
    res = run("compensate", chain / "params.json", "--reference", ref, "--export", tmp_path / "cmd.csv")
    assert res.exit_code == 0, res.output
    cmd = pd.read_csv(tmp_path / "cmd.csv")
    assert list(cmd.columns) == ["t", "u_x", "u_y", "u_z"] and len(cmd) == 2000
    from mbwpipe import simulate

    y = simulate(ideal_rig.params, cmd[["u_x", "u_y", "u_z"]].to_numpy())
    np.testing.assert_allclose(y[:, 0], 5 * np.sin(2 * np.pi * 5 * t), atol=1e-4)
    res = run("compensate", chain / "params.json", "-r", ref, "--export", tmp_path / "cmd.mcap")
    assert res.exit_code == 0, res.output
    assert read_recording(tmp_path / "cmd.mcap").source == "command"


def test_compensate_bad_inputs(chain, tmp_path):
    ref = tmp_path / "xy.csv"
    pd.DataFrame({"t": [0.0, 1.0], "y_x": [0.0, 1.0], "y_y": [0.0, 1.0]}).to_csv(ref, index=False)
    res = run("compensate", chain / "params.json", "-r", ref, "--export", tmp_path / "c.csv")
    assert_clean_error(res, "do not match", "missing y_z")
    big = tmp_path / "big.csv"
    pd.DataFrame({"t": [0.0, 1.0], "y_x": [0.0, 80.0], "y_y": [0.0, 0.0], "y_z": [0.0, 0.0]}).to_csv(big, index=False)
    res = run("compensate", chain / "params.json", "-r", big, "-o", tmp_path / "r.mcap", "--on-saturation", "stop")
    assert_clean_error(res, "amplifier limits")
    res = run("compensate", chain / "params.json", "-r", big, "--export", tmp_path / "c.csv")
    assert res.exit_code == 0 and "clamped" in res.stdout
    assert_clean_error(run("compensate", chain / "params.json", "--export", tmp_path / "c2.csv"), "one reference")
    assert not (tmp_path / "r.mcap").exists() and not (tmp_path / "c2.csv").exists()


def test_export_c_and_fast_references(chain, tmp_path):
    out = tmp_path / "c"
    res = run("compensate", chain / "params.json", "--export-c", out, "--sample-rate", 5000)
    assert res.exit_code == 0, res.output
    head = (out / "mbw_compensator.h").read_text()
    assert "#define MBW_SAMPLE_RATE_HZ 5000.0" in head and "#define MBW_PREVIEW 0" in head
    assert "parameters sha256" in head and (out / "mbw_compensator.c").exists()
    assert_clean_error(run("compensate", chain / "params.json", "--export-c", tmp_path / "d", "-r", "fast"),
                       "no --reference")
    assert_clean_error(run("compensate", chain / "params.json", "--export-c", tmp_path / "e", "--compensator",
                           "linear"), "bouc-wen or augmented")
    (tmp_path / "file").write_text("")
    assert_clean_error(run("compensate", chain / "params.json", "--export-c", tmp_path / "file"), "is a file")
    assert_clean_error(run("compensate", chain / "params.json", "--export-c", tmp_path / "f", "-o",
                           tmp_path / "r.mcap"), "exactly one of")
    assert not (tmp_path / "e").exists() and not (tmp_path / "r.mcap").exists()
    # a model of another shape than the default rig's: the export's limits and rate are not the rig's
    from mbwpipe import save_params

    from .conftest import rect_rig

    save_params(tmp_path / "one.json", rect_rig(1, 1).params)
    res = run("compensate", tmp_path / "one.json", "--export-c", tmp_path / "one")
    assert res.exit_code == 0, res.output
    assert "#define MBW_SAMPLE_RATE_HZ 10000.0" in (tmp_path / "one" / "mbw_compensator.h").read_text()
    res = run("compensate", chain / "params.json", "--rig", "pt230_94_ideal", "-r", "fast", "-o",
              tmp_path / "fast.mcap", "-q")
    assert res.exit_code == 0, res.output
    names = {e.name for e in read_recording(tmp_path / "fast.mcap").experiments}
    assert names == {"lissajous_fast", "raster_fast", "lissajous_fast.linear", "raster_fast.linear"}


def test_singular_D_on_the_command_line(tmp_path):
    from mbwpipe import BoucWenParams, save_params

    D = [[0.1, 0.2, 0.0], [0.05, 0.1, 0.0], [0.0, 0.0, 0.1]]  # rows a and b proportional
    save_params(tmp_path / "p.json", BoucWenParams(D=D, A=D, B=np.zeros((3, 3)), Gamma=np.zeros((3, 3)),
                                                   inputs=("a", "b", "c"), outputs=("a", "b", "c")))
    ref = tmp_path / "r.csv"
    pd.DataFrame({"t": [0.0, 1.0], "y_a": [0.0, 1.0], "y_b": [0.0, 0.5], "y_c": [0.0, 0.2]}).to_csv(ref, index=False)
    res = run("compensate", tmp_path / "p.json", "-r", ref, "--export", tmp_path / "c.csv")
    assert_clean_error(res, "singular", "--pinv")
    res = run("compensate", tmp_path / "p.json", "-r", ref, "--export", tmp_path / "c.csv", "--pinv")
    assert res.exit_code == 0, res.output


def test_evaluate_run_log_without_reference(tmp_path):
    t = np.arange(1000) / 1e3
    pd.DataFrame({"t": t, "u_x": 100 * np.sin(t), "u_y": 100 * np.cos(t), "y_x": np.sin(t),
                  "y_y": np.cos(t)}).to_csv(tmp_path / "run.csv", index=False)
    assert run("ingest", tmp_path / "run.csv", "-o", tmp_path / "run.mcap", "-q").exit_code == 0
    res = run("evaluate", tmp_path / "run.mcap", "-o", tmp_path / "m.json")
    assert_clean_error(res, "without its reference")
    assert not (tmp_path / "m.json").exists()


def test_negative_seed(tmp_path):
    assert_clean_error(run("characterize", "--seed", -1, "-o", tmp_path / "c.mcap"), "seed must be >= 0")
    assert_clean_error(run("scenario", "--seed", -1, "-o", tmp_path / "s.mcap", "--truth", tmp_path / "t.json"),
                       "seed must be >= 0")
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------
# measured data from devices we did not build (tests/data/*/SOURCE.md)
# --------------------------------------------------------------------------

DATA = __import__("pathlib").Path(__file__).parent / "data"


def ingest_and_identify(csv, tmp_path):
    """The two commands a lab runs on one exported record; the parameter file as a dict."""
    assert run("ingest", csv, "-o", tmp_path / "r.mcap", "-q").exit_code == 0
    res = run("identify", tmp_path / "r.mcap", "-o", tmp_path / "p.json", "-q")
    assert res.exit_code == 0, res.output
    return res, json.loads((tmp_path / "p.json").read_text())


def test_public_single_actuator_identified_to_its_noise(tmp_path):
    # chandratue/SmartHysteresis (MIT): one piezo actuator, a 150 V 1 Hz sine switched on mid-cycle
    res, doc = ingest_and_identify(DATA / "smarthysteresis" / "hysteresis_v_150_1hz.csv", tmp_path)
    tr = doc["fit"]["transfers"]["x<-x"]
    assert tr["rms_um"] <= 0.40 and tr["explained"] > 0.999
    assert ", variance explained x 99.9" in res.stdout and "outputs" not in doc["fit"]  # the summary, not the file
    p = load_params(tmp_path / "p.json")
    B, G = p.B[0, 0], p.Gamma[0, 0]
    assert B > 0 and abs(G) <= B  # the bounded class
    se = doc["fit"]["parameter_errors"]["standard_errors"]
    assert all(0 < se[f][0][0] < 0.2 * abs(getattr(p, f)[0, 0]) for f in ("D", "A", "B"))
    assert doc["identifiability"]["rank"] == 4
    # from h = 0 at the first sample the same record only admits a degenerate corner: refused, with the way out
    res = run("identify", tmp_path / "r.mcap", "-o", tmp_path / "p0.json", "--initial-state", "zero")
    assert_clean_error(res, "degenerate", "--initial-state fit")
    assert not (tmp_path / "p0.json").exists()


def test_public_unipolar_actuator(tmp_path):
    # yan9a/DiscreteBacklashOperator (MIT): a PI P-885.91 stack, 0-3.6 V unipolar control input, 200 Hz
    res, doc = ingest_and_identify(DATA / "p885" / "p885_model_1hz_3v6pp.csv", tmp_path)
    tr = doc["fit"]["transfers"]["p885<-p885"]
    assert tr["rms_pct"] < 1.3  # 1.21 % reached (the 1-2 sample sensor lag is outside the static model)
    # the record starts with a command step from rest: auto keeps that history, and the saturation is determined
    assert doc["provenance"]["stages"][0]["initial_state_choice"]["chosen"] == "rest"
    assert doc["fit"]["warnings"] == []
    # one amplitude, the initial state free: the fit runs along the D ~ A ridge, and identify says so
    res = run("identify", tmp_path / "r.mcap", "-o", tmp_path / "p_fit.json", "--initial-state", "fit")
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "p_fit.json").read_text())
    assert any("trade off" in w for w in doc["fit"]["warnings"]) and "trade off" in res.stderr


def test_augmented_compensation_when_diagnose_found_nothing(tmp_path, ideal_rig):
    # an augmented file whose diagnosis found no effect is the classical model: compensate says so and runs
    from mbwpipe.formats.params import ParamsFile, save_params

    save_params(tmp_path / "aug.json", ParamsFile(ideal_rig.params, provenance={"stage": "diagnose"}, effects=()))
    res = run("compensate", tmp_path / "aug.json", "--compensator", "augmented", "--baseline", "none",
              "--rig", "pt230_94_ideal", "-r", "triangles", "-o", tmp_path / "run.mcap", "-q")
    assert res.exit_code == 0, res.output
    assert "no diagnosed effect" in res.stderr
    # a plain identified file asked for the augmented compensator is still refused
    save_params(tmp_path / "p.json", ParamsFile(ideal_rig.params, provenance={"stage": "identify"}))
    res = run("compensate", tmp_path / "p.json", "--compensator", "augmented", "--rig", "pt230_94_ideal",
              "-r", "triangles", "-o", tmp_path / "run2.mcap")
    assert_clean_error(res, "effects")


def test_identify_summary_pairs_direct_transfers_by_index(tmp_path):
    # inputs a, b, c and outputs p, q: the direct transfers are p<-a and q<-b, whatever the names
    from mbwpipe.characterize import characterize

    from .conftest import rect_rig

    write_recording(tmp_path / "r.mcap", characterize(rect_rig(2, 3, seed=3)))
    res = run("identify", tmp_path / "r.mcap", "-o", tmp_path / "p.json")
    assert res.exit_code == 0, res.output
    assert "direct transfers RMS" in res.stdout
    assert json.loads((tmp_path / "p.json").read_text())["fit"]["direct_transfers"] == ["p<-a", "q<-b"]


def test_a_bad_thread_count_is_refused_before_any_work(tmp_path, monkeypatch):
    # MBWPIPE_THREADS is read by the thread pools; a bad value is refused when the command starts (not at the
    # first pool, seconds into the work) in one line, and nothing is written
    monkeypatch.setenv("MBWPIPE_THREADS", "two")
    out = tmp_path / "rec.mcap"
    res = CliRunner().invoke(app, ["characterize", "--rig", "pt230_94_ideal", "--suite", "paper", "-o", str(out)])
    assert res.exit_code != 0
    assert res.stderr.strip().splitlines() == ["mbwpipe characterize: error: MBWPIPE_THREADS must be a positive "
                                               "integer, got 'two'"]
    assert not out.exists() and not list(tmp_path.iterdir())
