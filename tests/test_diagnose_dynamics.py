"""diagnose on periodic multisines: the MIMO dynamic structure as the candidate dynamics, a dynamic model's
remainder, the gap format's version 3."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mbwpipe.cli import app
from mbwpipe.diagnose import periodic_only
from mbwpipe.formats.gap import FORMAT_VERSION, gap_document, read_gap
from mbwpipe.formats.params import read_params_file
from mbwpipe.formats.recording import read_recording, write_recording

DATA = Path(__file__).parent / "data"
GOLDEN = DATA / "golden"
pytestmark = pytest.mark.xdist_group("diagnose-dynamics")


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> Path:
    """The two-axis device with two coupled modes (a cascade of order 4), its orthogonal multisines, diagnosed
    without parameters (the linear core) with an order-4 dynamic candidate."""
    d = tmp_path_factory.mktemp("diagdyn")
    shutil.copy(DATA / "two_axis_modes.toml", d)
    runner = CliRunner()
    res = runner.invoke(app, ["characterize", "--rig", str(d / "two_axis_modes.toml"), "--suite",
                              "orthogonal_multisine", "-q", "-o", str(d / "ms.mcap")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["diagnose", str(d / "ms.mcap"), "-o", str(d / "gap.json"), "--report",
                              str(d / "gap.md"), "--augmented", str(d / "dyn.json"), "--order", "4", "-q"])
    assert res.exit_code == 0, res.output
    return d


def test_against_the_static_model_the_verdict_is_dynamics(chain) -> None:
    g = read_gap(chain / "gap.json")
    v = g.verdict
    assert v["effect"] == "dynamics" and v["effects"] == ["dynamics"] and v["forms"]["dynamics"] == "cascade, order 4"
    assert v["effect_axes"]["dynamics"] == ["x", "y"]
    h = g.heldout
    assert h["overall"]["shrinkage"] > 0.9 and all(h["shrinkage"][o] > 0.9 for o in ("x", "y"))
    p = g.periodic
    assert p is not None and p["model"] == "static" and not set(p["fit_records"]) & set(p["heldout_records"])
    assert h["records"] == p["heldout_records"] and len(p["heldout_records"]) == 6  # 3 levels x 1 group of 2
    assert p["dynamics"]["structure"] == "cascade" and p["dynamics"]["stopped_short"] is None
    assert g.candidates["dynamics"]["status"] == "found" and g.candidates["creep"]["status"].startswith("not tested")
    assert g.attribution["shares"]["dynamics"] > 0.99
    md = (chain / "gap.md").read_text()
    assert "**Verdict: `dynamics`**" in md and "## What remains" in md
    assert not list(chain.glob("gap_*.svg"))  # no segment classes to map
    aug = read_params_file(chain / "dyn.json")
    assert aug.dynamics is not None and aug.structure == "cascade" and aug.model.order == 4


def test_against_a_dynamic_model_it_reports_what_remains(chain, tmp_path) -> None:
    res = CliRunner().invoke(app, ["diagnose", str(chain / "ms.mcap"), "--params", str(chain / "dyn.json"), "-o",
                                   str(tmp_path / "gap.json"), "--report", str(tmp_path / "gap.md"), "-q"])
    assert res.exit_code == 0, res.output
    g = read_gap(tmp_path / "gap.json")
    v = g.verdict
    assert v["effects"] == [] and v["effect"] in ("none", "unexplained")  # no effect named
    assert g.candidates["dynamics"]["status"] == "in the model given"
    first = read_gap(chain / "gap.json").heldout
    for o in ("x", "y"):  # the same model on the same held-out records
        assert g.heldout["rms_before_um"][o] == pytest.approx(first["rms_after_um"][o], rel=1e-9)
        assert g.heldout["shrinkage"][o] == 0
    rem = g.periodic["remainder"]
    assert list(rem["levels"]) == ["10 V", "20 V", "40 V"]
    for cells in rem["levels"].values():
        for c in cells.values():
            assert c["variance_share"] < 2e-3  # a device identified well: < 0.2 % of the variance remains
            assert c["non_excited_share"] < 0.01  # the remainder lies at the excited bins: a linear misfit
    assert all(0.5 < x < 1.5 for x in rem["level_exponent"].values())
    assert "## What remains" in (tmp_path / "gap.md").read_text()


def test_a_dynamic_model_needs_periodic_multisines(chain, tmp_path) -> None:
    rec = read_recording(chain / "ms.mcap")
    flat = dataclasses.replace(rec, experiments=tuple(dataclasses.replace(e, period_samples=0)
                                                      for e in rec.experiments[:2]))
    assert periodic_only(rec) and not periodic_only(flat)
    write_recording(tmp_path / "flat.mcap", flat)
    res = CliRunner().invoke(app, ["diagnose", str(tmp_path / "flat.mcap"), "--params", str(chain / "dyn.json"),
                                   "-o", str(tmp_path / "gap.json")])
    assert res.exit_code == 2 and "periodic multisines" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "gap.json").exists()


def test_periodic_sines_and_mixed_recordings_take_the_segment_path(chain) -> None:
    rec = read_recording(GOLDEN / "recording_v2.mcap")  # periods 0, 0 and 5
    assert not periodic_only(rec)
    assert not periodic_only(dataclasses.replace(rec, experiments=rec.experiments[2:]))  # 5 samples: no multisine
    ms = read_recording(chain / "ms.mcap")
    e = ms.experiments[0]
    sine = 100 * np.sin(2 * np.pi * 3 * np.arange(len(e.t)) / e.period_samples)[:, None] * np.ones((1, 2))
    # a sine whose period ingest detected: periodic, two periods or more, no multisine
    assert not periodic_only(dataclasses.replace(ms, experiments=tuple(dataclasses.replace(x, U=sine)
                                                                       for x in ms.experiments)))
    # one group of realisations per level: nothing to hold out
    assert not periodic_only(dataclasses.replace(ms, experiments=tuple(x for x in ms.experiments
                                                                       if x.name.endswith(("r1", "r2")))))


def test_gap_v2_reads_as_version_3_without_periodic_and_is_written_as_version_2() -> None:
    g = read_gap(GOLDEN / "gap_v2.json")
    assert g.periodic is None
    body = json.loads((GOLDEN / "gap_v2.json").read_text(encoding="utf-8"))
    doc = gap_document(g)
    assert doc["version"] == 2 and FORMAT_VERSION == 3 and "periodic" not in doc
    assert {k: x for k, x in doc.items() if k != "version"} == {k: x for k, x in body.items() if k != "version"}
    v3 = read_gap(GOLDEN / "gap_v3.json")
    assert v3.periodic is not None and v3.verdict["effect"] == "dynamics" and gap_document(v3)["version"] == 3
    assert np.isfinite(v3.heldout["overall"]["shrinkage"])
