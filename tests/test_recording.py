"""The recording format: round trips, schema, version and corruption checks."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from mbwpipe.errors import FormatError, InputError
from mbwpipe.formats import recording as fmt
from mbwpipe.formats.recording import Experiment, Recording, read_recording, write_recording


def small_recording(N=25_000, k=2, n=3, seed=0):
    rng = np.random.default_rng(seed)
    exps = tuple(
        Experiment(f"e{i}", np.arange(N) / 1e3 + 0.5, rng.normal(size=(N, k)), rng.normal(size=(N, n)),
                   excited=("a",), kind="test", info={"i": i})
        for i in range(2)
    )
    return Recording(("a", "b")[:k], ("p", "q", "r")[:n], exps, source="lab", provenance={"x": 1})


def test_round_trip_is_exact(tmp_path):
    rec = small_recording()
    path = tmp_path / "r.mcap"
    write_recording(path, rec)
    back = read_recording(path)
    assert back.inputs == rec.inputs and back.outputs == rec.outputs
    assert back.source == "lab" and back.seed is None and back.provenance == {"x": 1}
    for a, b in zip(rec.experiments, back.experiments):
        assert a.name == b.name and a.excited == b.excited and a.kind == b.kind and a.info == b.info
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.U, b.U)
        np.testing.assert_array_equal(a.Y, b.Y)


def test_period_round_trips_and_is_written_in_the_experiment_record(tmp_path):
    rec = small_recording(N=1000)
    e0, e1 = rec.experiments
    rec = Recording(rec.inputs, rec.outputs, (dataclasses.replace(e0, period_samples=250), e1), source="lab")
    write_recording(tmp_path / "r.mcap", rec)
    back = read_recording(tmp_path / "r.mcap")
    assert [e.period_samples for e in back.experiments] == [250, 0]
    assert back.select(None, ["q"]).experiments[0].period_samples == 250
    with open(tmp_path / "r.mcap", "rb") as fh:
        meta = [dict(m.metadata) for m in make_reader(fh).iter_metadata()]
    assert meta[0]["version"] == "2" and [m["period_samples"] for m in meta[1:]] == ["250", "0"]


def test_period_is_validated():
    t = np.arange(12.0)
    for bad, message in ((5, "not a whole number of periods of 5"), (-1, "non-negative integer"),
                         (2.0, "non-negative integer"), (True, "non-negative integer")):
        with pytest.raises(InputError, match=message):
            Experiment("e", t, np.zeros((12, 1)), np.zeros((12, 1)), period_samples=bad)
    assert Experiment("e", t, np.zeros((12, 1)), np.zeros((12, 1)), period_samples=np.int64(12)).period_samples == 12


def test_same_content_same_bytes(tmp_path):
    write_recording(tmp_path / "a.mcap", small_recording())
    write_recording(tmp_path / "b.mcap", small_recording())
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_blocks_and_schema_decode_with_plain_mcap_tools(tmp_path):
    # a third party needs only the MCAP library and the declared ros2msg schema
    rec = small_recording(N=25_000)
    path = tmp_path / "r.mcap"
    write_recording(path, rec)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        schema = next(iter(summary.schemas.values()))
        assert schema.encoding == "ros2msg" and schema.name == fmt.SCHEMA_NAME
        assert b"float64[] values" in schema.data
        counts = summary.statistics.channel_message_counts
        assert sum(counts.values()) == 2 * 2 * 3  # 2 experiments x (u, y) x 3 blocks of 10,000
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["mbwpipe.recording"]["version"] == str(fmt.FORMAT_VERSION) == "2"
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
        y = next(c for c in summary.channels.values() if c.topic == "/e0/y")
        assert json.loads(y.metadata["columns"]) == ["p", "q", "r"] and y.metadata["unit"] == "µm"


def test_blocks_decode_with_a_third_party_ros2_decoder(tmp_path):
    """Every block decodes with mcap-ros2-support's CDR decoder, from the schema text alone, to the recording's arrays."""
    from mcap_ros2.decoder import DecoderFactory  # a test dependency (pyproject: test extras)

    rec = small_recording(N=25_000)
    path = tmp_path / "r.mcap"
    write_recording(path, rec)
    rows: dict[str, int] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, _msg, block in reader.iter_decoded_messages():
            assert schema.name == fmt.SCHEMA_NAME
            name, signal = channel.topic.strip("/").split("/")
            e = rec.experiment(name)
            arr = {"u": e.U, "y": e.Y}[signal]
            first, n = block.first_sample, len(block.t)
            assert first == rows.get(channel.topic, 0), "blocks out of order or missing"
            assert block.n_columns == arr.shape[1] == len(json.loads(channel.metadata["columns"]))
            assert len(block.values) == n * block.n_columns
            np.testing.assert_array_equal(np.asarray(block.t), e.t[first:first + n])
            np.testing.assert_array_equal(np.asarray(block.values).reshape(n, block.n_columns),
                                          arr[first:first + n])
            rows[channel.topic] = first + n
    assert rows == {f"/{e.name}/{s}": e.n_samples for e in rec.experiments for s in ("u", "y")}


def test_newer_version_is_rejected(tmp_path, monkeypatch):
    monkeypatch.setattr(fmt, "FORMAT_VERSION", 99)
    path = tmp_path / "new.mcap"
    write_recording(path, small_recording(N=100))
    monkeypatch.setattr(fmt, "FORMAT_VERSION", 1)
    with pytest.raises(FormatError, match="version 99 is newer"):
        read_recording(path)


def test_other_mcap_is_rejected(tmp_path):
    path = tmp_path / "other.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata("something", {"format": "rosbag2"})
        w.finish()
    with pytest.raises(FormatError, match="not an mbwpipe recording"):
        read_recording(path)


@pytest.mark.parametrize("cut", [10, 5000, -100])
def test_truncated_and_corrupt_files(tmp_path, cut):
    good = tmp_path / "g.mcap"
    write_recording(good, small_recording(N=5000))
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(good.read_bytes()[:cut])
    with pytest.raises(FormatError):
        read_recording(bad)


def test_not_mcap_and_missing(tmp_path):
    (tmp_path / "x.mcap").write_text("hello")
    with pytest.raises(FormatError):
        read_recording(tmp_path / "x.mcap")
    with pytest.raises(FormatError, match="no such"):
        read_recording(tmp_path / "missing.mcap")


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    path = tmp_path / "r.mcap"

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(fmt, "_encode_block", boom)
    with pytest.raises(RuntimeError):
        write_recording(path, small_recording(N=100))
    assert list(tmp_path.iterdir()) == []


def test_experiment_validation():
    t = np.arange(10.0)
    with pytest.raises(InputError, match="strictly increasing"):
        Experiment("e", t[::-1], np.zeros((10, 1)), np.zeros((10, 1)))
    with pytest.raises(InputError, match="NaN"):
        Experiment("e", t, np.full((10, 1), np.nan), np.zeros((10, 1)))
    with pytest.raises(InputError, match="samples"):
        Experiment("e", t, np.zeros((9, 1)), np.zeros((10, 1)))
    with pytest.raises(InputError, match="name"):
        Experiment("a b/c", t, np.zeros((10, 1)), np.zeros((10, 1)))
    e = Experiment("e", t, np.zeros((10, 1)), np.zeros((10, 2)))
    with pytest.raises(InputError, match="declares"):
        Recording(("a", "b"), ("p", "q"), (e,))
    with pytest.raises(InputError, match="duplicate"):
        Recording(("a",), ("p", "q"), (e, e))


def test_select_channels():
    rec = small_recording(N=100, k=2, n=3)
    sub = rec.select(None, ["q"])
    assert sub.outputs == ("q",) and sub.experiments[0].Y.shape == (100, 1)
    np.testing.assert_array_equal(sub.experiments[0].Y[:, 0], rec.experiments[0].Y[:, 1])
    with pytest.raises(InputError, match="at rest"):
        rec.select(["a"], ["q"])  # the random U moves both inputs
    with pytest.raises(InputError, match="asked for"):
        rec.select(["a", "b", "zz"])


def test_excited_inputs():
    U = np.zeros((100, 3))
    U[:, 1] = np.linspace(0, 100, 100)
    U[:, 2] = 1e-3
    assert fmt.excited_inputs(U, ("x", "y", "z")) == ("y",)
