"""identify's ``initial_state="auto"`` on the public measured records of ``tests/data`` (training records only)."""

from __future__ import annotations

from pathlib import Path

from mbwpipe.identify import identify
from mbwpipe.ingest import ingest

DATA = Path(__file__).resolve().parent / "data"


def test_auto_keeps_rest_on_the_p885_record_that_starts_with_a_step_from_rest():
    res = identify(ingest([DATA / "p885" / "p885_model_1hz_3v6pp.csv"]))
    choice = res.stages[0]["initial_state_choice"]
    assert choice["chosen"] == "rest"
    energy = choice["residual_energy"]
    assert energy["fit"] < energy["rest"] < 1.15 * energy["fit"]  # a free state absorbs 9 %: model-class misfit
    assert not any("trade off" in w for w in res.fit["warnings"])  # D and A determined (the free state: 1.0000)


def test_auto_fits_the_state_of_the_smarthysteresis_record_whose_rest_fit_is_degenerate():
    # 3.26 s at 0 V, then a switch-on at -87 V: h = 0 at 0 V admits no bounded loop, the state there is remanent
    res = identify(ingest([DATA / "smarthysteresis" / "hysteresis_v_150_1hz.csv"]))
    choice = res.stages[0]["initial_state_choice"]
    assert choice["chosen"] == "fit" and choice["reason"].startswith("rest refused") and "degenerate" in choice["reason"]
    assert res.fit["transfers"]["x<-x"]["rms_um"] < 0.24
