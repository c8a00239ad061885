"""figures: each report figure drawn from small real inputs, valid SVG, its panels, the same bytes twice."""

from __future__ import annotations

import html
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mbwpipe import figures
from mbwpipe.cli import app
from mbwpipe.compensate import CompensateOptions, run_log
from mbwpipe.evaluate import evaluate
from mbwpipe.formats.blind import BlindResult
from mbwpipe.formats.gap import read_gap
from mbwpipe.formats.recording import write_recording
from mbwpipe.references import builtin
from mbwpipe.reports import blind_report, figure_path, gap_report

GOLDEN = Path(__file__).parent / "data" / "golden"
SCENARIO4 = pytest.mark.xdist_group("scenario4")  # shares seed 4's run with test_diagnose (conftest.scenario_chain)


def panels(svg: bytes) -> int:
    """The number of axes matplotlib wrote (``<g id="axes_N">``), after checking the bytes are an SVG document."""
    root = ET.fromstring(svg)
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    return sum(1 for g in root.iter("{http://www.w3.org/2000/svg}g") if g.get("id", "").startswith("axes_"))


def texts(svg: bytes) -> str:
    """The figure's strings, one a line: with text drawn as paths, matplotlib writes each in a comment."""
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.fromstring(svg, parser=parser)
    return "\n".join(html.unescape((c.text or "").strip()) for c in root.iter(ET.Comment))  # written escaped


@pytest.fixture(scope="module")
def runs(ideal_rig):
    """A run log of the ideal 3x3 rig driven with its own model: the paper's references and the fast ones,
    each with the compensator and the linear baseline."""
    refs = builtin("paper", ideal_rig.params) + builtin("fast", ideal_rig.params)
    return run_log(ideal_rig.params, refs, ideal_rig, CompensateOptions(), seed=3)


@pytest.fixture(scope="module")
def evaluated(ideal_rec, runs):
    return evaluate([("char", ideal_rec), ("run", runs)]), [ideal_rec, runs]


def test_loops_before_and_after(evaluated):
    m, recs = evaluated
    svg = figures.loops_svg(m, recs)
    assert panels(svg) == 18  # 3 outputs x 3 inputs, before and after
    assert figures.loops_svg(m, recs) == svg
    t = texts(svg)
    for label in ("U_x (V)", "U_z (V)", "x_ref (µm)", "z (µm)", "h/H", "H_cpl/H", "bouc-wen"):
        assert label in t, label
    assert b"<dc:date>" not in svg and b"Matplotlib v" not in svg  # nothing that changes from run to run
    # before compensation only (no run logs): the 9 open-loop panels, no reference on any axis
    before = figures.loops_svg(evaluate([("char", recs[0])]), recs[:1])
    assert panels(before) == 9 and "x_ref (µm)" not in texts(before)


def test_lissajous_scan_with_the_baseline(evaluated):
    m, recs = evaluated
    svg = figures.lissajous_svg(m, recs)
    assert panels(svg) == 5  # the scan, x and y against time, their errors
    assert figures.lissajous_svg(m, recs) == svg
    t = texts(svg)
    for label in ("x (µm)", "y (µm)", "t (s)", "x − x_ref (µm)", "reference", "linear", "bouc-wen"):
        assert label in t, label
    assert figures.lissajous_svg(evaluate([("char", recs[0])]), recs[:1]) is None  # no run: no figure


def test_fast_tracking_one_row_per_fast_reference(evaluated):
    m, recs = evaluated
    svg = figures.fast_tracking_svg(m, recs)
    assert panels(svg) == 6  # lissajous_fast and raster_fast: the scan and two errors each
    assert figures.fast_tracking_svg(m, recs) == svg
    assert "lissajous_fast" in texts(svg) and "raster_fast" in texts(svg)


def test_the_users_matplotlib_settings_neither_change_the_bytes_nor_are_changed(evaluated):
    import matplotlib as mpl

    m, recs = evaluated
    svg = figures.lissajous_svg(m, recs)
    with mpl.rc_context({"lines.linewidth": 5.0, "font.size": 20.0, "svg.hashsalt": None}):
        assert figures.lissajous_svg(m, recs) == svg
        assert mpl.rcParams["lines.linewidth"] == 5.0 and mpl.rcParams["svg.hashsalt"] is None


def test_gap_figures():
    g = read_gap(GOLDEN / "gap_v2.json")
    svg = figures.attribution_svg(g)
    assert panels(svg) == 2 and figures.attribution_svg(g) == svg  # the shares, the held-out RMS
    assert "creep" in texts(svg) and "remaining" in texts(svg) and "held-out RMS (µm)" in texts(svg)
    svg = figures.residual_svg(g)
    assert panels(svg) == 2 and figures.residual_svg(g) == svg  # the map and its colour bar
    assert "p<-a" in texts(svg)
    assert figures.attribution_svg(read_gap(GOLDEN / "gap_v1.json")) is None  # version 1: no attribution


def blind_result() -> BlindResult:
    """Four hand-made trials, scored by the real scorer."""
    from mbwpipe.blind import score

    def trial(seed, hidden, named, shrink):
        return {"seed": seed, "truth": {"effects": [{"type": h, "variant": "default", "axes": ["x"],
                                                     "magnitude": {"k": 0.1}} for h in hidden]},
                "verdict": {"effect": named[0] if named else "none", "effects": named, "axes": ["x"]},
                "exact": set(hidden) == set(named), "heldout_shrinkage": dict(zip(hidden, shrink)),
                "heldout_excess_shrinkage": {h: min(1.0, s + 0.1) for h, s in zip(hidden, shrink)}}

    trials = [trial(0, [], [], []), trial(1, ["creep"], ["creep"], [0.8]), trial(2, ["creep"], ["drift"], [0.1]),
              trial(3, ["drift", "creep"], ["drift", "creep"], [0.5, 0.9])]
    return BlindResult(suite="standard", campaign="compound", seeds=(0, 3), score=score(trials),
                       trials=tuple(trials))


def test_blind_figures_and_report(tmp_path):
    b = blind_result()
    svg = figures.confusion_svg(b)
    assert panels(svg) == 1 and figures.confusion_svg(b) == svg
    assert "hidden effect (truth)" in texts(svg) and "dominant verdict" in texts(svg)
    assert b.score["confusion"]["creep"]["drift"] == 1 and "1" in texts(svg).splitlines()  # the count written
    svg = figures.shrinkage_svg(b)
    assert panels(svg) == 2  # of the RMS, of the excess over the noise
    assert "shrinkage on the effect's axes (%)" in texts(svg) and "creep\n(n=3)" in texts(svg)
    files = blind_report(b, tmp_path / "b.md")
    assert [p.name for p, _ in files] == ["b.md", "b_shrinkage.svg", "b_confusion.svg"]
    md = files[0][1].decode()
    assert "![Held-out shrinkage per hidden effect](b_shrinkage.svg)" in md and "](b_confusion.svg)" in md


def test_figures_are_named_by_the_report_and_linked_relatively(tmp_path):
    assert figure_path(tmp_path / "sub" / "my report.md", "loops") == tmp_path / "sub" / "my report_loops.svg"
    g = read_gap(GOLDEN / "gap_v2.json")
    files = gap_report(g, tmp_path / "my report.md")
    md = files[0][1].decode()
    assert "](<my report_attribution.svg>)" in md and "](<my report_residual.svg>)" in md
    assert str(tmp_path) not in md  # relative links only


def test_matplotlib_is_imported_only_when_a_figure_is_drawn():
    code = ("import sys, mbwpipe, mbwpipe.cli, mbwpipe.reports, mbwpipe.figures; "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_evaluate_writes_the_report_with_its_figures_or_nothing(tmp_path, ideal_rec, runs):
    write_recording(tmp_path / "rec.mcap", ideal_rec)
    write_recording(tmp_path / "run.mcap", runs)
    run = lambda *a: CliRunner().invoke(app, [str(x) for x in a])
    out = tmp_path / "out"
    res = run("evaluate", tmp_path / "rec.mcap", tmp_path / "run.mcap", "-o", out / "m.json", "--report",
              out / "report.md", "-q")
    assert res.exit_code == 0, res.output
    md = (out / "report.md").read_text()
    for name in ("loops", "lissajous", "fast"):
        svg = out / f"report_{name}.svg"
        assert f"](report_{name}.svg)" in md
        assert panels(svg.read_bytes()) > 0
    assert md.index("](report_loops.svg)") < md.index("## Loops before compensation")  # beside Table I
    # a figure that cannot be written (a folder in its place): no file of the command is written
    bad = tmp_path / "bad"
    (bad / "r_lissajous.svg").mkdir(parents=True)
    res = run("evaluate", tmp_path / "rec.mcap", tmp_path / "run.mcap", "-o", bad / "m.json", "--report",
              bad / "r.md", "-q")
    assert res.exit_code == 5, res.output
    assert sorted(p.name for p in bad.iterdir()) == ["r_lissajous.svg"]  # no m.json, r.md or other figure


@SCENARIO4
def test_diagnose_report_links_its_figures(scenario_chain):
    c = scenario_chain(4)
    md = (c.folder / "gap.md").read_text()
    for name in ("attribution", "residual"):
        assert f"](gap_{name}.svg)" in md
        assert panels((c.folder / f"gap_{name}.svg").read_bytes()) == 2
