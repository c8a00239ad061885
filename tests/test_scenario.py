"""Scenarios for blind tests: drawn from a seed, the truth sealed apart from the recording."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from typer.testing import CliRunner

from mbwpipe.cli import app
from mbwpipe.formats.recording import read_recording
from mbwpipe.effects import build_effects
from mbwpipe.formats.rig import parse_rig
from mbwpipe.scenario import CHOICES, LIBRARY, OPEN_SET, VARIANTS, draw, draw_compound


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
    assert truth["sealed"] is True and truth["version"] == 2 and truth["campaign"] == "single"
    assert [e["type"] for e in truth["effects"]] == ["creep"] and truth["effects"][0]["axes"]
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


def test_compound_campaign_draws_sets_variants_and_open_set_effects():
    drawn = [draw_compound(s) for s in range(120)]
    assert draw_compound(11).rig_text == drawn[11].rig_text and draw_compound(11).hidden == drawn[11].hidden
    counts = Counter(sum(e["type"] in LIBRARY for e in d.hidden) for d in drawn)
    assert set(counts) == {0, 1, 2, 3} and counts[2] + counts[3] > 40
    variants = Counter((e["type"], e["variant"]) for d in drawn for e in d.hidden)
    assert set(variants) == {(t, v[0]) for t, vs in VARIANTS.items() for v in vs}  # every variant occurs
    opens = [d for d in drawn if any(e["type"] in OPEN_SET for e in d.hidden)]
    assert any(len(d.hidden) == 1 for d in opens) and any(len(d.hidden) > 1 for d in opens)  # alone and beside
    for d in drawn:
        cfg = parse_rig(d.rig_text)
        assert [e.name for e in build_effects(cfg.effects, cfg)] == [e["type"] for e in d.hidden]
        types = [e["type"] for e in d.hidden]
        assert len(types) == len(set(types)) and all(e["axes"] for e in d.hidden)
        assert d.truth().effects == d.hidden and d.campaign == "compound"
    # most library effects come in a form other than the one the diagnosis candidates mirror
    default_forms = {("creep", "input, 0.1-100 s"), ("dynamics", "one mode"), ("asymmetry", "input, quadratic"),
                     ("drift", "ramp")}
    lib = [(e["type"], e["variant"]) for d in drawn for e in d.hidden if e["type"] in LIBRARY]
    assert sum(v not in default_forms for v in lib) > 0.6 * len(lib)


def test_compound_scenario_on_the_command_line(tmp_path):
    seed = next(s for s in range(100) if len(draw_compound(s).hidden) >= 2)
    res = CliRunner().invoke(app, ["scenario", "--seed", str(seed), "--campaign", "compound", "-o",
                                   str(tmp_path / "r.mcap"), "--truth", str(tmp_path / "t.json"), "-q"])
    assert res.exit_code == 0, res.output
    truth = json.loads((tmp_path / "t.json").read_text())
    assert truth["campaign"] == "compound" and len(truth["effects"]) >= 2
    assert all(e["type"].encode() not in (tmp_path / "r.mcap").read_bytes() for e in truth["effects"])
    bad = CliRunner().invoke(app, ["scenario", "--seed", "1", "--campaign", "triple", "-o", str(tmp_path / "x.mcap"),
                                   "--truth", str(tmp_path / "x.json")])
    assert bad.exit_code == 2 and "--campaign" in bad.stderr and not (tmp_path / "x.mcap").exists()


def test_a_scenario_refuses_a_base_rig_with_a_dynamic_model():
    """Its matrices are perturbed in the rig's text: a dynamic model (or one in a parameter file) has none there."""
    from pathlib import Path

    from mbwpipe.errors import InputError

    rig = Path(__file__).resolve().parents[1] / "docs" / "examples" / "one_axis_mode.toml"
    for make in (draw, draw_compound):
        with pytest.raises(InputError, match="a scenario perturbs a static rig's"):
            make(1, base=str(rig))
