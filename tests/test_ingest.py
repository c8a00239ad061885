"""ingest: lab exports (CSV, .mat, .npz, .npy) into recordings."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.io import savemat
from typer.testing import CliRunner

from mbwpipe.cli import app
from mbwpipe.errors import FormatError, InputError
from mbwpipe.formats.lab import LabOptions, read_lab_file
from mbwpipe.formats.recording import read_recording
from mbwpipe.ingest import ingest, ingest_arrays

N = 2000


def signals(k=2, n=3, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(N) / 1e3
    U = np.column_stack([100 * np.sin(2 * np.pi * (0.5 + j) * t) for j in range(k)])
    Y = U @ rng.normal(0.1, 0.02, (k, n)) + 0.01 * rng.normal(size=(N, n))
    return t, U, Y


def write_csv(path, t, U, Y, ins=("a", "b"), outs=("p", "q", "r")):
    df = pd.DataFrame({"t": t} | {f"u_{nm}": U[:, j] for j, nm in enumerate(ins)}
                      | {f"y_{nm}": Y[:, i] for i, nm in enumerate(outs)})
    df.to_csv(path, index=False)
    return df


def test_csv(tmp_path):
    t, U, Y = signals()
    write_csv(tmp_path / "run 1.csv", t, U, Y)
    rec = ingest([tmp_path / "run 1.csv"])
    assert rec.source == "lab" and rec.inputs == ("a", "b") and rec.outputs == ("p", "q", "r")
    e = rec.experiments[0]
    assert e.name == "run_1" and e.excited == ("a", "b") and e.kind == "lab"
    np.testing.assert_allclose(e.U, U)
    np.testing.assert_allclose(e.Y, Y)
    assert rec.provenance["files"][0]["path"] == "run 1.csv" and len(rec.provenance["files"][0]["sha256"]) == 64


def test_csv_rename_units_and_rate(tmp_path):
    t, U, Y = signals(k=1, n=1)
    pd.DataFrame({"Volt": U[:, 0] * 1e3, "Disp": Y[:, 0] * 1e-6}).to_csv(tmp_path / "s.csv", index=False)
    opts = LabOptions(rename={"Volt": "u_x", "Disp": "y_x"}, input_unit="mV", output_unit="m", sample_rate_hz=1e3)
    rec = ingest([tmp_path / "s.csv"], opts)
    e = rec.experiments[0]
    np.testing.assert_allclose(e.t, t)
    np.testing.assert_allclose(e.U[:, 0], U[:, 0])
    np.testing.assert_allclose(e.Y[:, 0], Y[:, 0])


def test_nm_output_unit(tmp_path):
    t, U, Y = signals(k=1, n=1)
    write_csv(tmp_path / "s.csv", t, U, Y * 1e3, ins=("x",), outs=("x",))
    e = ingest([tmp_path / "s.csv"], LabOptions(output_unit="nm")).experiments[0]
    np.testing.assert_allclose(e.Y[:, 0], Y[:, 0])


def test_mat_matrices_and_columns(tmp_path):
    t, U, Y = signals(k=3, n=2)
    savemat(tmp_path / "m1.mat", {"t": t, "U": U, "Y": Y, "inputs": np.array(["x", "y", "z"], dtype=object),
                                  "outputs": np.array(["x", "y"], dtype=object)})
    savemat(tmp_path / "m2.mat", {"t": t, "u_x": U[:, 0], "u_y": U[:, 1], "u_z": U[:, 2], "y_x": Y[:, 0],
                                  "y_y": Y[:, 1]})
    rec = ingest([tmp_path / "m1.mat", tmp_path / "m2.mat"])
    assert rec.inputs == ("x", "y", "z") and rec.outputs == ("x", "y")
    for e in rec.experiments:
        np.testing.assert_allclose(e.U, U)
        np.testing.assert_allclose(e.Y, Y)


def test_numpy_files(tmp_path):
    t, U, Y = signals(k=1, n=2)
    np.savez(tmp_path / "a.npz", t=t, U=U, Y=Y)
    arr = np.zeros(N, dtype=[("t", "f8"), ("u_u1", "f8"), ("y_y1", "f8"), ("y_y2", "f8")])
    arr["t"], arr["u_u1"], arr["y_y1"], arr["y_y2"] = t, U[:, 0], Y[:, 0], Y[:, 1]
    np.save(tmp_path / "b.npy", arr)
    np.save(tmp_path / "c.npy", np.column_stack([t, U, Y]))
    rec = ingest([tmp_path / "a.npz", tmp_path / "b.npy", tmp_path / "c.npy"],
                 LabOptions(columns=["t", "u_u1", "y_y1", "y_y2"]))
    assert [e.name for e in rec.experiments] == ["a", "b", "c"]
    for e in rec.experiments:
        np.testing.assert_allclose(e.Y, Y)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda df: df.drop(columns=["y_p", "y_q", "y_r"]), "no output columns"),
        (lambda df: df.drop(columns=["u_a", "u_b"]), "no input columns"),
        (lambda df: df.assign(u_a=np.where(np.arange(N) == 10, np.nan, df["u_a"])), "NaN"),
        (lambda df: df.assign(t=df["t"].to_numpy()[::-1]), "not strictly increasing"),
        (lambda df: df.drop(columns=["t"]), "sample rate"),
        (lambda df: df.assign(u_a=["x"] + list(df["u_a"].iloc[1:])), "non-numeric"),
    ],
)
def test_bad_csv(tmp_path, make, message):
    t, U, Y = signals()
    df = write_csv(tmp_path / "x.csv", t, U, Y)
    make(df).to_csv(tmp_path / "x.csv", index=False)
    with pytest.raises(InputError, match=message):
        ingest([tmp_path / "x.csv"])


@pytest.mark.parametrize(
    "text, message",
    [
        ("# rig A\n\nt,u_a,y_a\n0,1,1\n   \n1,2,2 # ok\n\n2,x,3\n", "column 'u_a' has a non-numeric value at line 8 "),
        ("# rig A\nt,u_a,y_a\n0,1,1\n# a pause\n2,2,2\n1,3,3\n", "not strictly increasing (at line 6 "),
        ("t,u_a,y_a\n0,1,1\n\n1,,2\n", "inputs has NaN or missing values (first at line 4 "),
    ],
)
def test_csv_errors_name_the_line_of_the_file(tmp_path, text, message):
    # the line a text editor shows: from 1, the header, comments and blank lines counted
    (tmp_path / "x.csv").write_text(text)
    with pytest.raises(InputError, match=re.escape(message + "of the file, counting from 1 with the header")):
        ingest([tmp_path / "x.csv"])


def test_array_errors_name_the_sample_from_1(tmp_path):
    np.save(tmp_path / "x.npy", np.array([[0.0, 1.0, 1.0], [2.0, 2.0, 2.0], [1.0, 3.0, 3.0]]))
    with pytest.raises(InputError, match=re.escape("not strictly increasing (at sample 3, counting from 1)")):
        ingest([tmp_path / "x.npy"], LabOptions(columns=["t", "u_a", "y_a"]))


def test_mismatched_files(tmp_path):
    t, U, Y = signals()
    write_csv(tmp_path / "a.csv", t, U, Y)
    write_csv(tmp_path / "b.csv", t, U, Y, outs=("p", "q", "s"))
    with pytest.raises(InputError, match="differ"):
        ingest([tmp_path / "a.csv", tmp_path / "b.csv"])


def test_unreadable_files(tmp_path):
    (tmp_path / "x.xlsx").write_text("?")
    with pytest.raises(FormatError, match="unknown lab file type"):
        read_lab_file(tmp_path / "x.xlsx")
    (tmp_path / "y.mat").write_bytes(b"\x00" * 10)
    with pytest.raises(FormatError):
        read_lab_file(tmp_path / "y.mat")
    with pytest.raises(FormatError, match="no such"):
        read_lab_file(tmp_path / "nope.csv")
    with pytest.raises(InputError, match="unit"):
        LabOptions(output_unit="furlong")


def test_repeated_csv_column_is_refused(tmp_path):
    (tmp_path / "dup.csv").write_text("t,u_x,u_x,y_x\n0,1,2,3\n1,2,3,4\n")
    with pytest.raises(InputError, match="'u_x' appears 2 times"):
        read_lab_file(tmp_path / "dup.csv", LabOptions())


# --------------------------------------------------------------------------
# periods: given, detected, and from periodic arrays
# --------------------------------------------------------------------------

FSM = Path(__file__).parent / "data" / "fsm"
runner = CliRunner()


def cli(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_clean_error(res, code, *fragments):
    assert res.exit_code == code, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("mbwpipe ingest: error: "), res.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


def periodic_signals(P=250, periods=8, noise=0.002, seed=0):
    """A 2-input random-phase multisine of ``periods`` periods of P samples at 1 kHz; outputs a linear mix."""
    rng = np.random.default_rng(seed)
    F = np.zeros((P // 2 + 1, 2), complex)
    F[1:40] = np.exp(2j * np.pi * rng.random((39, 2)))
    one = np.fft.irfft(F, n=P, axis=0)
    one *= 50 / one.std(axis=0)
    U = np.tile(one, (periods, 1))
    U += noise / np.sqrt(2) * U.std(axis=0) * rng.normal(size=U.shape)
    t = np.arange(U.shape[0]) / 1e3
    return t, U, U @ rng.normal(0.1, 0.02, (2, 3))


def test_ingest_detects_the_period_of_each_experiment(tmp_path):
    t, U, Y = periodic_signals(P=250)
    write_csv(tmp_path / "multisine.csv", t, U, Y)
    t2, U2, Y2 = signals()
    write_csv(tmp_path / "sines.csv", t2, U2, Y2)  # 1 and 3 periods of two sines: the first input repeats once
    rec = ingest([tmp_path / "multisine.csv", tmp_path / "sines.csv"])
    assert [e.period_samples for e in rec.experiments] == [250, 0]
    assert rec.provenance["options"]["period_samples"] is None


def test_a_given_period_is_every_experiments_and_must_divide_its_length(tmp_path):
    t, U, Y = periodic_signals(P=250)
    write_csv(tmp_path / "m.csv", t, U, Y)
    assert ingest([tmp_path / "m.csv"], period=500).experiments[0].period_samples == 500
    assert ingest([tmp_path / "m.csv"], period=0).experiments[0].period_samples == 0  # forced: not periodic
    with pytest.raises(InputError, match="experiment m: 2000 samples are not a whole number of periods of 300"):
        ingest([tmp_path / "m.csv"], period=300)


def test_cli_period_mismatch_is_one_line_exit_2_and_no_file(tmp_path):
    t, U, Y = periodic_signals(P=250)
    write_csv(tmp_path / "m.csv", t, U, Y)
    res = cli("ingest", tmp_path / "m.csv", "--period", 300, "-o", tmp_path / "r.mcap")
    one_clean_error(res, 2, "m: 2000 samples are not a whole number of periods of 300 samples")
    assert not (tmp_path / "r.mcap").exists()
    res = cli("ingest", tmp_path / "m.csv", "-o", tmp_path / "r.mcap")
    assert res.exit_code == 0 and "period 250 samples (1 of 1 experiments)" in res.stdout
    res = cli("ingest", tmp_path / "m.csv", "--period", 0, "-o", tmp_path / "r.mcap")
    assert res.exit_code == 0 and res.stdout.strip().endswith("2000 samples, not periodic")
    assert read_recording(tmp_path / "r.mcap").experiments[0].period_samples == 0


def test_arrays_one_experiment_per_realisation_or_per_period():
    opts = LabOptions(output_unit="m", sample_rate_hz=6400.0)
    u, y = np.load(FSM / "u_100mV_train.npy"), np.load(FSM / "y_100mV_train.npy")
    rec = ingest_arrays([(FSM / "u_100mV_train.npy", FSM / "y_100mV_train.npy")], opts)
    (e,) = rec.experiments
    assert (e.name, e.n_samples, e.period_samples, rec.inputs, rec.outputs) == (
        "100mV_train_r1", 16384, 8192, ("u1", "u2", "u3"), ("y1", "y2", "y3"))
    np.testing.assert_array_equal(e.U, np.concatenate([u[:, :, 0, 0], u[:, :, 0, 1]]))
    np.testing.assert_allclose(e.Y, 1e6 * np.concatenate([y[:, :, 0, 0], y[:, :, 0, 1]]))  # m -> µm
    np.testing.assert_array_equal(e.t, np.arange(16384) / 6400.0)  # continuous across the periods
    rec = ingest_arrays([(FSM / "u_100mV_train.npy", FSM / "y_100mV_train.npy"),
                         (FSM / "u_100mV_test.npy", FSM / "y_100mV_test.npy")], opts, split="period")
    assert [x.name for x in rec.experiments] == ["100mV_train_r1_p1", "100mV_train_r1_p2",
                                                 "100mV_test_r1_p1", "100mV_test_r1_p2"]
    assert {x.n_samples for x in rec.experiments} == {x.period_samples for x in rec.experiments} == {8192}
    p2 = rec.experiments[1]
    np.testing.assert_array_equal(p2.U, u[:, :, 0, 1])
    assert p2.t[0] == 8192 / 6400.0  # the realisation's clock
    assert [f["path"] for f in rec.provenance["files"]][:2] == ["u_100mV_train.npy", "y_100mV_train.npy"]
    assert rec.provenance["options"]["split"] == "period"
    renamed = ingest_arrays([(FSM / "u_100mV_test.npy", FSM / "y_100mV_test.npy")],
                            LabOptions(sample_rate_hz=6400.0, rename={"u_u1": "u_a", "y_y3": "y_c"}))
    assert renamed.inputs == ("a", "u2", "u3") and renamed.outputs == ("y1", "y2", "c")


def test_arrays_of_a_wrong_shape_are_refused(tmp_path):
    good = np.zeros((64, 3, 2, 2))
    good[:, 0] = np.sin(np.arange(64) / 3)[:, None, None]
    cases = {
        "not 4-D": (np.zeros((64, 3)), good, "shape (N, channel, realisation, period), got (64, 3)"),
        "N": (good, np.zeros((32, 3, 2, 2)), "differ in their samples a period N"),
        "R": (good, np.zeros((64, 3, 1, 2)), "differ in their realisations R"),
        "P": (good, np.zeros((64, 3, 2, 3)), "differ in their periods P"),
    }
    np.save(tmp_path / "u_ok.npy", good)
    np.save(tmp_path / "y_ok.npy", good)
    for case, (u, y, message) in cases.items():
        np.save(tmp_path / "u_x.npy", u)
        np.save(tmp_path / "y_x.npy", y)
        with pytest.raises(InputError, match=re.escape(message)):
            ingest_arrays([(tmp_path / "u_x.npy", tmp_path / "y_x.npy")], LabOptions(sample_rate_hz=1e3))
        # a bad second pair: one line, exit 2, and nothing written for the good first pair either
        res = cli("ingest", "--arrays", f"{tmp_path / 'u_ok.npy'},{tmp_path / 'y_ok.npy'}", "--arrays",
                  f"{tmp_path / 'u_x.npy'},{tmp_path / 'y_x.npy'}", "--sample-rate", 1000, "-o", tmp_path / "r.mcap")
        one_clean_error(res, 2, message)
        assert not (tmp_path / "r.mcap").exists()
    with pytest.raises(InputError, match="give the sample rate"):
        ingest_arrays([(tmp_path / "u_ok.npy", tmp_path / "y_ok.npy")])
    with pytest.raises(FormatError, match="no such file"):
        ingest_arrays([(tmp_path / "u_ok.npy", tmp_path / "y_missing.npy")], LabOptions(sample_rate_hz=1e3))


def test_cli_arrays_on_the_mirror_subset(tmp_path):
    res = cli("ingest", "--arrays", f"{FSM / 'u_100mV_train.npy'},{FSM / 'y_100mV_train.npy'}",
              "--arrays", f"{FSM / 'u_100mV_test.npy'},{FSM / 'y_100mV_test.npy'}",
              "--sample-rate", 6400, "--output-unit", "m", "-o", tmp_path / "fsm.mcap")
    assert res.exit_code == 0, res.output
    assert res.stdout.strip() == (f"{tmp_path / 'fsm.mcap'}: 2 experiments, 3 inputs x 3 outputs, 32768 samples, "
                                  "period 8192 samples (2 of 2 experiments)")
    rec = read_recording(tmp_path / "fsm.mcap")
    assert [e.name for e in rec.experiments] == ["100mV_train_r1", "100mV_test_r1"]
    assert all(e.excited == ("u1", "u2", "u3") for e in rec.experiments)
    res = cli("ingest", FSM / "u_100mV_train.npy", "--arrays", f"{FSM / 'u_100mV_train.npy'},x.npy",
              "-o", tmp_path / "r.mcap")
    one_clean_error(res, 2, "lab files or --arrays pairs, not both")
    res = cli("ingest", "--arrays", str(FSM / "u_100mV_train.npy"), "-o", tmp_path / "r.mcap")
    one_clean_error(res, 2, "--arrays takes U.npy,Y.npy")
    one_clean_error(cli("ingest", "-o", tmp_path / "r.mcap"), 2, "no input files given: lab files, or --arrays")
    assert not (tmp_path / "r.mcap").exists()
