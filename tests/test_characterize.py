"""characterize: the protocol and the recording it writes."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe.characterize import characterize
from mbwpipe.errors import InputError
from mbwpipe.formats.recording import read_recording, write_recording
from mbwpipe.protocols import get_suite


def test_paper_protocol(ideal_rec):
    names = [e.name for e in ideal_rec.experiments]
    assert names == ["major_x", "major_y", "major_z", "minor_x", "minor_y", "minor_z", "multi_u"]
    assert ideal_rec.source == "simulated" and ideal_rec.rig_config
    for e in ideal_rec.experiments:
        assert e.sample_rate_hz == pytest.approx(1e4)
    major = ideal_rec.experiment("major_y")
    assert major.excited == ("y",) and major.duration_s == pytest.approx(7.5)
    u = major.U[:, 1]
    assert u[0] == 0.0 and u[1] > 0  # starts at 0 V going up
    assert u.max() == pytest.approx(200.0) and u.min() == pytest.approx(-200.0)
    assert np.all(major.U[:, [0, 2]] == 0.0)
    assert ideal_rec.experiment("minor_z").U[:, 2].max() == pytest.approx(100.0)
    multi = ideal_rec.experiment("multi_u")
    assert multi.excited == ("x", "y", "z") and multi.duration_s == pytest.approx(10.0)
    np.testing.assert_allclose(multi.U[2500], 150 * np.sin(2 * np.pi * np.array([0.4, 0.3, 0.5]) * 0.25))


def test_paper_strokes(ideal_rec):
    # the paper measured ~55 µm (x), ~56 µm (y), ~6 µm (z) peak to peak at ±200 V (Table I)
    ptp = {e.name: np.ptp(e.Y, axis=0) for e in ideal_rec.experiments}
    assert ptp["major_x"][0] == pytest.approx(55.0, rel=0.03)
    assert ptp["major_y"][1] == pytest.approx(56.0, rel=0.03)
    assert ptp["major_z"][2] == pytest.approx(6.0, rel=0.1)


def test_same_seed_same_bytes(tmp_path, noisy_rig):
    write_recording(tmp_path / "a.mcap", characterize(noisy_rig, seed=3))
    write_recording(tmp_path / "b.mcap", characterize(noisy_rig, seed=3))
    write_recording(tmp_path / "c.mcap", characterize(noisy_rig, seed=4))
    a, b, c = ((tmp_path / f"{x}.mcap").read_bytes() for x in "abc")
    assert a == b and a != c
    assert read_recording(tmp_path / "a.mcap").seed == 3


def test_unknown_suite():
    with pytest.raises(InputError, match="unknown suite"):
        get_suite("nope", ("x",))


def test_one_input_rig_has_no_multi_experiment():
    assert [s.name for s in get_suite("paper", ("x",))] == ["major_x", "minor_x"]
