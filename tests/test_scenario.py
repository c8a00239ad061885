"""Scenarios for blind tests: drawn from a seed, the truth sealed apart from the recording."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
from typer.testing import CliRunner

from mbwpipe.cli import app
from mbwpipe.formats.recording import read_recording
from mbwpipe.scenario import CHOICES, LIBRARY, draw


def test_draws_cover_every_choice_and_are_reproducible():
    drawn = [draw(s) for s in range(60)]
    counts = Counter(d.effect for d in drawn)
    assert set(counts) == set(CHOICES)
    assert draw(7).rig_text == draw(7).rig_text and draw(7).magnitude == draw(7).magnitude
    for d in drawn:
        if d.effect == "none":
            assert d.axes == () and "[[effects]]" not in d.rig_text
        else:
            assert d.axes and f'type = "{d.effect}"' in d.rig_text
    assert set(LIBRARY) < set(CHOICES) and "play" in CHOICES


def test_recording_withholds_the_effect(tmp_path):
    runner = CliRunner()
    seed = next(s for s in range(100) if draw(s).effect == "creep")
    res = runner.invoke(app, ["scenario", "--seed", str(seed), "-o", str(tmp_path / "r.mcap"),
                              "--truth", str(tmp_path / "t.json"), "-q"])
    assert res.exit_code == 0, res.output
    rec = read_recording(tmp_path / "r.mcap")
    assert rec.rig_config is None and "effect" not in json.dumps(rec.provenance)
    assert b"creep" not in (tmp_path / "r.mcap").read_bytes()
    truth = json.loads((tmp_path / "t.json").read_text())
    assert truth["sealed"] is True and truth["effect"] == "creep" and truth["axes"]
    assert {e.name for e in rec.experiments} >= {"hold_x", "fast40_z", "multi_u"}
    res2 = runner.invoke(app, ["scenario", "--seed", str(seed), "-o", str(tmp_path / "r2.mcap"),
                               "--truth", str(tmp_path / "t2.json"), "-q"])
    assert res2.exit_code == 0
    assert (tmp_path / "r.mcap").read_bytes() == (tmp_path / "r2.mcap").read_bytes()
    assert (tmp_path / "t.json").read_bytes() == (tmp_path / "t2.json").read_bytes()


def test_scenario_models_are_perturbed():
    a, b = draw(1), draw(2)
    from mbwpipe.formats.rig import parse_rig

    Da, Db = parse_rig(a.rig_text).params.D, parse_rig(b.rig_text).params.D
    assert not np.array_equal(Da, Db)
    np.testing.assert_allclose(Da, parse_rig(draw(1).rig_text).params.D)
