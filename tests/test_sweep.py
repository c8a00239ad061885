"""sweep: the compensator of one parameter file on plants perturbed around it."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mbwpipe._io import to_json
from mbwpipe.cli import app
from mbwpipe.errors import FormatError, InputError
from mbwpipe.formats.params import save_params
from mbwpipe.formats.rig import load_rig
from mbwpipe.formats.sweep import SweepResult, read_sweep, sweep_document, write_sweep
from mbwpipe.model import BoucWenParams
from mbwpipe.reports import sweep_markdown
from mbwpipe.sweep import perturbed, summarize, sweep

GOLDEN = Path(__file__).parent / "data" / "golden"


@pytest.fixture(scope="module")
def nominal() -> BoucWenParams:
    return load_rig("pt230_94_ideal").params


@pytest.fixture(scope="module")
def params_file(nominal, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sweep") / "params.json"
    save_params(path, nominal)
    return path


@pytest.fixture(scope="module")
def narrow(nominal) -> SweepResult:
    return sweep(nominal, plants=4, spread=0.02, seed=3, jobs=1)


@pytest.fixture(scope="module")
def wide(nominal) -> SweepResult:
    return sweep(nominal, plants=4, spread=0.2, seed=3, jobs=1)


def test_perturbation_is_uniform_within_the_spread_and_seeded(nominal):
    rng = np.random.default_rng(5)
    p = perturbed(nominal, rng, 0.1)
    for name in ("D", "A", "B", "Gamma"):
        nom, new = getattr(nominal, name), getattr(p, name)
        nz = nom != 0
        factor = new[nz] / nom[nz]
        assert np.all(np.abs(factor - 1) <= 0.1 + 1e-12) and np.any(np.abs(factor - 1) > 0.05)
    again = perturbed(nominal, np.random.default_rng(5), 0.1)
    assert all(np.array_equal(getattr(p, m), getattr(again, m)) for m in ("D", "A", "B", "Gamma"))
    assert p.inputs == nominal.inputs and p.outputs == nominal.outputs


def test_spread_zero_gives_every_plant_the_nominal_figures(nominal):
    res = sweep(nominal, plants=2, spread=0.0, seed=1, jobs=1)
    assert all(p == res.nominal for p in res.per_plant)
    for group, cells in res.summary.items():
        for key, v in cells.items():
            assert v["median"] == v["p5"] == v["p95"] == v["nominal"] == res.nominal[group][key], (group, key)
    # the bare plant is the compensator's model: its own residue, near 0 (Table I's "after" at its best)
    assert max(res.nominal["hysteresis"].values()) < 1e-6


def test_a_larger_spread_widens_the_5_95_range(narrow, wide):
    def width(res: SweepResult, group: str) -> float:
        return sum(v["p95"] - v["p5"] for v in res.summary[group].values())

    for group in ("hysteresis", "coupling"):
        assert width(wide, group) > 3 * width(narrow, group) > 0
    hx = wide.summary["hysteresis"]["x"]
    assert hx["min"] <= hx["p5"] <= hx["median"] <= hx["p95"] <= hx["max"] and hx["n"] == 4
    assert hx["median"] == pytest.approx(float(np.median([p["hysteresis"]["x"] for p in wide.per_plant])))


def test_summary_of_hand_made_figures():
    nom = {"hysteresis": {"x": 1.0}, "coupling": {"y<-x": None}}
    plants = [{"hysteresis": {"x": float(v)}, "coupling": {"y<-x": None}} for v in range(1, 22)]  # 1 .. 21
    s = summarize(nom, plants)
    assert s["hysteresis"]["x"] == {"nominal": 1.0, "median": 11.0, "p5": 2.0, "p95": 20.0, "min": 1.0,
                                    "max": 21.0, "n": 21}
    assert s["coupling"]["y<-x"] == {"nominal": None, "median": None, "p5": None, "p95": None, "min": None,
                                     "max": None, "n": 0}


def test_writes_reads_back_and_reports(wide, tmp_path):
    write_sweep(tmp_path / "s.json", wide)
    assert read_sweep(tmp_path / "s.json") == wide
    text = sweep_markdown(wide)
    assert "| hysteresis | x |" in text and "±20 %" in text and "uniform" in text


def test_golden_v1_reads_and_writes_back():
    path = GOLDEN / "sweep_v1.json"
    s = read_sweep(path)
    assert s.plants == 1 and s.summary["hysteresis"]["p"]["median"] == 0.5
    assert to_json(sweep_document(s)) == path.read_text(encoding="utf-8")


def test_rig_with_other_names_and_bad_options_refused(nominal):
    rect = BoucWenParams(D=[[0.1]], A=[[0.03]], B=[[0.005]], Gamma=[[0.001]], inputs=("a",), outputs=("p",))
    with pytest.raises(InputError, match="rig pt230.94-ideal has inputs"):
        sweep(rect, plants=1, spread=0.1, seed=0, rig=load_rig("pt230_94_ideal"))
    mode_rig = load_rig(Path(__file__).resolve().parents[1] / "docs" / "examples" / "one_axis_mode.toml")
    with pytest.raises(InputError, match="rig one-axis-mode has a dynamic model"):
        sweep(mode_rig.params, plants=1, spread=0.1, seed=0, rig=mode_rig)
    for kwargs, message in [({"plants": 0}, "plants >= 1"), ({"spread": -0.1}, r"spread must be in \[0, 1\)"),
                            ({"spread": 1.0}, "spread must be"), ({"spread": float("nan")}, "spread must be"),
                            ({"seed": -1}, "seed and jobs")]:
        opts = {"plants": 1, "spread": 0.1, "seed": 0} | kwargs
        with pytest.raises(InputError, match=message):
            sweep(nominal, **opts)


def test_format_rejects_inconsistent_documents(tmp_path):
    body = json.loads((GOLDEN / "sweep_v1.json").read_text(encoding="utf-8"))
    for case, content, message in [("count", body | {"plants": 2}, "1 plants listed for plants = 2"),
                                   ("newer", body | {"version": 2}, "newer than this mbwpipe")]:
        (tmp_path / f"{case}.json").write_text(json.dumps(content))
        with pytest.raises(FormatError, match=message):
            read_sweep(tmp_path / f"{case}.json")


def test_command_line_is_byte_reproducible(params_file, tmp_path):
    runner = CliRunner()
    outs = []
    for name in ("a", "b"):
        res = runner.invoke(app, ["sweep", str(params_file), "--plants", "2", "--spread", "0.1", "--seed", "7",
                                  "--jobs", "1", "-o", str(tmp_path / f"{name}.json"), "--report",
                                  str(tmp_path / f"{name}.md"), "-q"])
        assert res.exit_code == 0, res.output
        outs.append(((tmp_path / f"{name}.json").read_bytes(), (tmp_path / f"{name}.md").read_bytes()))
    assert outs[0] == outs[1]
    assert "2 plants at ±10 %, h/H after compensation, median (5-95 %): x " in res.output
    doc = json.loads(outs[0][0])
    assert doc["format"] == "mbwpipe.sweep" and doc["seed"] == 7 and len(doc["per_plant"]) == 2
    assert doc["provenance"]["params"] == "params.json" and len(doc["provenance"]["params_sha256"]) == 64


@pytest.mark.parametrize("args,message", [
    (["--spread", "-0.1"], r"spread must be in \[0, 1\)"),
    (["--plants", "0"], "plants >= 1"),
    (["--rig", "no_such_rig"], "no_such_rig"),
])
def test_command_line_bad_input_is_one_line_and_writes_nothing(params_file, tmp_path, args, message):
    res = CliRunner().invoke(app, ["sweep", str(params_file), "-o", str(tmp_path / "s.json"), "--report",
                                   str(tmp_path / "s.md"), "-q", *args])
    assert res.exit_code != 0
    assert len(res.output.strip().splitlines()) == 1 and res.output.startswith("mbwpipe sweep: error: ")
    assert re.search(message, res.output), res.output
    assert not list(tmp_path.iterdir())


def test_command_line_missing_parameter_file(tmp_path):
    res = CliRunner().invoke(app, ["sweep", str(tmp_path / "missing.json"), "-o", str(tmp_path / "s.json"), "-q"])
    assert res.exit_code == 3 and len(res.output.strip().splitlines()) == 1
    assert "mbwpipe sweep: error: " in res.output and "missing.json" in res.output
    assert not list(tmp_path.iterdir())
