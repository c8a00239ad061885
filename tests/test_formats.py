"""Every file format reads its golden v1 file; the JSON result formats write it back byte for byte."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mbwpipe._io import to_json
from mbwpipe._version import __version__
from mbwpipe.errors import FormatError
from mbwpipe.formats import blind as fblind
from mbwpipe.formats import gap as fgap
from mbwpipe.formats import metrics as fmetrics
from mbwpipe.formats import truth as ftruth
from mbwpipe.formats.params import params_to_json, read_params_file
from mbwpipe.formats.recording import read_recording
from mbwpipe.formats.reference import command_csv, read_reference_csv
from mbwpipe.formats.rig import load_rig

GOLDEN = Path(__file__).parent / "data" / "golden"

# (module, reader, document builder, golden file of the current version, a key every version has)
JSON_FORMATS = [
    (fmetrics, fmetrics.read_metrics, fmetrics.metrics_document, "metrics_v1.json", "inputs"),
    (fgap, fgap.read_gap, fgap.gap_document, "gap_v3.json", "heldout"),
    (fblind, fblind.read_blind, fblind.blind_document, "blind_v3.json", "score"),
    (ftruth, ftruth.read_truth, ftruth.truth_document, "truth_v2.json", "seed"),
]


def test_recording_v1():
    rec = read_recording(GOLDEN / "recording_v1.mcap")
    assert (rec.inputs, rec.outputs, rec.source, rec.seed) == (("a", "b"), ("p", "q"), "simulated", 7)
    e, run = rec.experiments
    t = np.arange(0, 0.02, 1e-3)
    np.testing.assert_array_equal(e.t, t)
    np.testing.assert_array_equal(e.U[:, 0], 100 * np.sin(2 * np.pi * 50 * t))
    np.testing.assert_array_equal(e.Y[:, 1], 0.01 * e.U[:, 0])
    assert e.R is None and e.info == {"frequency_hz": 50.0} and e.kind == "sine"
    np.testing.assert_array_equal(run.R, 0.5 * run.Y)
    assert run.info["compensator"] == "bouc-wen" and rec.rig_config == 'format = "mbwpipe.rig"\n'
    assert e.period_samples == 0 and run.period_samples == 0  # v1 has no period: not periodic


def test_recording_v2_reads_its_periods():
    rec = read_recording(GOLDEN / "recording_v2.mcap")
    v1 = read_recording(GOLDEN / "recording_v1.mcap")
    assert [e.name for e in rec.experiments] == ["sine_a", "run_a", "periodic_a"]
    assert [e.period_samples for e in rec.experiments] == [0, 0, 5]
    for a, b in zip(rec.experiments, v1.experiments):
        np.testing.assert_array_equal(a.U, b.U)
    p = rec.experiments[2]
    np.testing.assert_allclose(p.U[5:], p.U[:-5], atol=1e-12)  # 4 periods of 5 samples


def test_params_v1_reads_and_writes_back():
    path = GOLDEN / "params_v1.json"
    doc = read_params_file(path)
    np.testing.assert_array_equal(doc.params.Gamma, [[0.001, 0.0], [0.0, -0.0005]])
    assert doc.params.inputs == ("a", "b") and doc.effects[0]["type"] == "creep"
    # the writer records the version that writes it; everything else comes back byte for byte
    golden = path.read_text(encoding="utf-8").replace('"mbwpipe_version": "0.1.0"', f'"mbwpipe_version": "{__version__}"')
    assert params_to_json(doc) == golden


def test_rig_v1():
    cfg = load_rig(GOLDEN / "rig_v1.toml")
    assert cfg.name == "pt230.94-ideal" and cfg.inputs == ("x", "y", "z")
    assert cfg.params.D[0, 0] == 0.1663


def test_params_refuses_unknown_keys_naming_the_closest(tmp_path):
    body = json.loads((GOLDEN / "params_v1.json").read_text(encoding="utf-8"))
    for content, message in ((body | {"provenence": {}}, r"unknown key provenence \(did you mean provenance\?\)"),
                             (body | {"surprise": 1}, r"unknown key surprise \(known: format, version, ")):
        (tmp_path / "p.json").write_text(json.dumps(content))
        with pytest.raises(FormatError, match=message):
            read_params_file(tmp_path / "p.json")
    # every key the writer writes, the optional effects included, reads
    (tmp_path / "p.json").write_text(params_to_json(read_params_file(GOLDEN / "params_v1.json")))
    assert read_params_file(tmp_path / "p.json").effects


def test_reference_and_command_csv_v1():
    name, t, R = read_reference_csv(GOLDEN / "reference_v1.csv", ("p", "q"))
    np.testing.assert_array_equal(t, [0.0, 0.001, 0.002])
    np.testing.assert_array_equal(R, [[0.0, 0.0], [0.5, -0.25], [1.0, -0.5]])
    t = np.arange(0, 0.003, 1e-3)
    U = np.column_stack([100 * np.sin(2 * np.pi * 50 * t), np.zeros_like(t)])
    assert command_csv(t, U, ("a", "b")) == (GOLDEN / "commands_v1.csv").read_bytes()


@pytest.mark.parametrize("module,read,document,name,key", JSON_FORMATS, ids=[f[3] for f in JSON_FORMATS])
def test_json_format_v1_reads_and_writes_back(module, read, document, name, key):
    path = GOLDEN / name
    obj = read(path)
    assert obj.mbwpipe_version == "0.1.0"
    assert to_json(document(obj)) == path.read_text(encoding="utf-8")


@pytest.mark.parametrize("module,read,document,name,key", JSON_FORMATS, ids=[f[3] for f in JSON_FORMATS])
def test_json_format_rejects_newer_other_and_incomplete_files(tmp_path, module, read, document, name, key):
    body = json.loads((GOLDEN / name).read_text(encoding="utf-8"))
    cases = {
        "newer": (body | {"version": module.FORMAT_VERSION + 1}, "newer than this mbwpipe"),
        "other": (body | {"format": "mbwpipe.other"}, f"not an {module.FORMAT_NAME} file"),
        "unknown": (body | {"surprise": 1}, "unknown keys surprise"),
        "incomplete": ({k: v for k, v in body.items() if k != key}, f"lacks {key}"),
    }
    for case, (content, message) in cases.items():
        p = tmp_path / f"{case}.json"
        p.write_text(json.dumps(content))
        with pytest.raises(FormatError, match=message):
            read(p)
    with pytest.raises(FormatError, match="not a JSON"):
        (tmp_path / "broken.json").write_text("{")
        read(tmp_path / "broken.json")


def test_every_golden_names_its_format_and_version():
    for path in GOLDEN.glob("*_v*.json"):
        body = json.loads(path.read_text(encoding="utf-8"))
        assert path.stem.endswith(f"_v{body['version']}"), path.name
    for module, _, _, name, _ in JSON_FORMATS:
        assert name.endswith(f"_v{module.FORMAT_VERSION}.json")  # the round-trip file is the current version
        stem = name.rsplit("_v", 1)[0]
        for v in range(1, module.FORMAT_VERSION + 1):  # and every version a reader reads has its golden file
            assert (GOLDEN / f"{stem}_v{v}.json").exists(), f"{stem}_v{v}.json"


def test_truth_v1_reads_as_one_effect_of_the_single_campaign():
    t = ftruth.read_truth(GOLDEN / "truth_v1.json")
    assert t.campaign == "single" and t.types == ("creep",) and t.seed == 4
    assert t.effects[0]["axes"] == ["p"] and t.effects[0]["magnitude"] == {"gain_per_decade": 0.012}
    assert ftruth.truth_document(t)["version"] == 2  # written back as today's version


def test_blind_v1_reads_rescored():
    b = fblind.read_blind(GOLDEN / "blind_v1.json")
    assert b.campaign == "single" and b.seeds == (4, 4)
    (tr,) = b.trials
    assert tr["exact"] is True and tr["truth"]["effects"][0]["type"] == "creep"
    assert tr["heldout_shrinkage"] == {"creep": 0.8}
    assert b.score["exact_set"] == 1.0 and b.score["per_effect"]["creep"]["recall"] == 1.0


def test_blind_v2_reads_rescored_with_wilson_intervals():
    b = fblind.read_blind(GOLDEN / "blind_v2.json")
    assert b.score["exact_set"] == 1.0 and b.score["exact_set_ci95"][1] == 1.0  # 1 of 1
    assert b.score["per_effect"]["creep"]["recall_ci95"] == pytest.approx([0.2065, 1.0], abs=1e-4)
    assert b.score["compound_exact_ci95"] is None and fblind.blind_document(b)["version"] == 3


def test_gap_without_a_verdict_is_refused(tmp_path):
    body = json.loads((GOLDEN / "gap_v1.json").read_text(encoding="utf-8"))
    body["verdict"] = {"axes": []}
    (tmp_path / "g.json").write_text(json.dumps(body))
    with pytest.raises(FormatError, match="verdict.effect"):
        fgap.read_gap(tmp_path / "g.json")


def test_gap_v1_reads_with_the_forms_of_v1():
    g = fgap.read_gap(GOLDEN / "gap_v1.json")
    assert g.verdict["forms"] == {"creep": "input"} and g.verdict["effect_axes"] == {"creep": ["p"]}
    assert g.attribution is None
    assert fgap.gap_document(g)["version"] == fgap.PLAIN_VERSION == 2  # no periodic section: version 2
