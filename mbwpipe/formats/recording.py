"""The recording format: experiments of a piezo rig in one MCAP file.

This module alone knows the format.  A recording holds named experiments,
each with its time base ``t`` (N,) in s, inputs ``U`` (N, k) in V and
outputs ``Y`` (N, n) in µm, and what was excited.

Layout of format ``mbwpipe.recording`` version 2
------------------------------------------------
- Metadata record ``mbwpipe.recording``: ``format``, ``version`` (integer as
  text), ``mbwpipe_version``, ``source`` (``simulated`` or ``lab``), ``seed``
  (text, empty if none), ``inputs`` and ``outputs`` (JSON lists of names),
  (``source`` is ``command`` for compensator commands exported for a real
  rig: their ``y`` is the model's prediction; ``model`` for a prediction of
  ``mbwpipe predict``: a recording's inputs, the model's outputs),
  ``provenance`` (JSON object).
- One metadata record ``mbwpipe.experiment`` per experiment, in order:
  ``name``, ``n_samples``, ``excited`` (JSON list of input names), ``kind``,
  ``info`` (JSON object), ``time_offset_ns``, ``period_samples`` (integer as
  text: the samples of one period of a periodic input, the experiment being a
  whole number of periods; ``0``: not periodic or unknown).
- Attachment ``rig.toml`` (media type ``application/toml``) when the
  recording was simulated: the rig configuration it came from.
- Channels ``/<experiment>/u``, ``/<experiment>/y`` and, for run logs of
  compensate, ``/<experiment>/ref`` (the reference, µm), message encoding
  ``cdr``, schema ``mbwpipe_msgs/msg/SampleBlock`` (``ros2msg``), so that any
  MCAP tool that reads ROS 2 messages decodes them.  Channel metadata gives
  ``experiment``, ``signal``, ``columns`` (JSON list) and ``unit``.  Each
  message is a block of up to ``BLOCK_SAMPLES`` consecutive samples; the
  log time of a block is its first sample's time plus the experiment's
  ``time_offset_ns`` (experiments follow one another on the file's clock).

Readers accept versions up to ``FORMAT_VERSION`` and reject newer ones.
Version 1 is version 2 without ``period_samples``; it reads as period 0.
"""

from __future__ import annotations

import functools
import json
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._version import __version__
from .._io import atomic_output, check_version
from .._arrays import column_ranges
from ..errors import FormatError, InputError

FORMAT_NAME = "mbwpipe.recording"
FORMAT_VERSION = 2
BLOCK_SAMPLES = 10_000
SCHEMA_NAME = "mbwpipe_msgs/msg/SampleBlock"
SCHEMA_TEXT = """\
# mbwpipe recording format v1: a block of consecutive samples of one signal
# group (inputs u in V, or outputs y in µm) of one experiment.
# Column names and unit are in the channel metadata ("columns", "unit").
uint32 first_sample   # index of the block's first sample in its experiment
uint32 n_columns
float64[] t           # time of each sample, s
float64[] values      # row-major, len(t) x n_columns
"""
SOURCES = ("simulated", "lab", "command", "model")  # command: computed for a real rig, y = model prediction;
# model: a recording's inputs with the outputs a model predicts for them (mbwpipe predict)
_CDR_HEADER = b"\x00\x01\x00\x00"  # CDR, little endian

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Experiment:
    """One experiment: sampled inputs and outputs on a common time base.

    Parameters
    ----------
    name : str
        Unique within the recording (letters, digits, ``_ - .``).
    t : array_like, shape (N,)
        Sample times in s, strictly increasing.
    U : array_like, shape (N, k)
        Inputs in V.
    Y : array_like, shape (N, n)
        Outputs in µm.
    excited : tuple of str
        Names of the inputs that move; empty means "infer from U".
    kind : str
        Free label of the protocol step (``major``, ``minor``, ``multi``, ``lab`` ...).
        Stages never branch on it: they classify from the signals.
    info : dict
        JSON-serialisable details (waveform, saturation counts ...).
    R : array_like, shape (N, n), optional
        The reference the outputs were to follow, µm (run logs of compensate).
    period_samples : int
        Samples of one period of a periodic input; the experiment is then a
        whole number of periods (N % period_samples == 0).  0: not periodic
        or unknown.

    Raises
    ------
    InputError
        A bad name, fewer than 2 samples, arrays of different lengths or
        shapes, NaN or infinite values, time not strictly increasing, or a
        period that is negative, not an integer or does not divide N.
    """

    name: str
    t: FloatArray
    U: FloatArray
    Y: FloatArray
    excited: tuple[str, ...] = ()
    kind: str = ""
    info: dict[str, Any] = field(default_factory=dict)
    R: FloatArray | None = None
    period_samples: int = 0

    def __post_init__(self) -> None:
        if not self.name or any(not (c.isalnum() or c in "_-.") for c in self.name):
            raise InputError(f"experiment name {self.name!r}: use letters, digits and _ - . only")
        t = np.ascontiguousarray(self.t, dtype=np.float64).reshape(-1)
        U = np.ascontiguousarray(self.U, dtype=np.float64)
        Y = np.ascontiguousarray(self.Y, dtype=np.float64)
        if U.ndim == 1:
            U = U[:, None]
        if Y.ndim == 1:
            Y = Y[:, None]
        N = t.shape[0]
        if N < 2:
            raise InputError(f"experiment {self.name}: needs at least 2 samples, got {N}")
        if U.shape[0] != N or Y.shape[0] != N:
            raise InputError(
                f"experiment {self.name}: t has {N} samples, U {U.shape[0]}, Y {Y.shape[0]}"
            )
        R = None
        if self.R is not None:
            R = np.ascontiguousarray(self.R, dtype=np.float64)
            R = R[:, None] if R.ndim == 1 else R
            if R.shape != Y.shape:
                raise InputError(f"experiment {self.name}: reference has shape {R.shape}, outputs {Y.shape}")
        for label, arr in (("t", t), ("U", U), ("Y", Y)) + ((("R", R),) if R is not None else ()):
            if not np.all(np.isfinite(arr)):
                bad = int(np.argmax(~np.isfinite(arr).reshape(N, -1).all(axis=1)))
                raise InputError(f"experiment {self.name}: {label} has NaN or infinite values (first at sample {bad})")
        dt = np.diff(t)
        if np.any(dt <= 0):
            bad = int(np.argmax(dt <= 0)) + 1
            raise InputError(f"experiment {self.name}: time is not strictly increasing at sample {bad}")
        P = self.period_samples
        if isinstance(P, bool) or not isinstance(P, (int, np.integer)) or P < 0:
            raise InputError(f"experiment {self.name}: period_samples must be a non-negative integer, got {P!r}")
        if P and N % int(P):
            raise InputError(f"experiment {self.name}: {N} samples are not a whole number of periods of {int(P)}")
        object.__setattr__(self, "period_samples", int(P))
        for arr in (t, U, Y) + ((R,) if R is not None else ()):
            arr.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "U", U)
        object.__setattr__(self, "Y", Y)
        object.__setattr__(self, "excited", tuple(self.excited))
        object.__setattr__(self, "info", dict(self.info))

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.t.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.t[-1] - self.t[0])

    @property
    def sample_rate_hz(self) -> float:
        """Mean sample rate, Hz."""
        return (self.n_samples - 1) / self.duration_s


@dataclass(frozen=True, eq=False)
class Recording:
    """A set of experiments on one rig (simulated or real).

    Parameters
    ----------
    inputs, outputs : tuple of str
        Names of the k inputs (V) and n outputs (µm), shared by all experiments.
    experiments : tuple of Experiment
        At least one, with distinct names.
    source : {"simulated", "lab", "command", "model"}
        Where the data come from (``command``: compensator commands exported
        for a real rig, whose outputs are the model's prediction; ``model``: a
        recording's inputs and the outputs a model predicts for them).
    seed : int or None
        Seed of a simulated recording.
    provenance : dict
        JSON-serialisable: what made it (rig name, input file hashes, options).
    rig_config : str or None
        Text of the rig configuration (TOML) of a simulated recording.

    Raises
    ------
    InputError
        An unknown source, repeated or missing names, no experiment, or
        experiments whose channels do not match the names.
    """

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    experiments: tuple[Experiment, ...]
    source: str = "lab"
    seed: int | None = None
    provenance: dict[str, Any] = field(default_factory=dict)
    rig_config: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "outputs", tuple(self.outputs))
        object.__setattr__(self, "experiments", tuple(self.experiments))
        if self.source not in SOURCES:
            raise InputError(f"source must be one of {SOURCES}, got {self.source!r}")
        for label, names in (("inputs", self.inputs), ("outputs", self.outputs)):
            if not names or len(set(names)) != len(names):
                raise InputError(f"recording {label} must be distinct names, got {list(names)}")
        if not self.experiments:
            raise InputError("a recording needs at least one experiment")
        seen: set[str] = set()
        k, n = len(self.inputs), len(self.outputs)
        for e in self.experiments:
            if e.name in seen:
                raise InputError(f"duplicate experiment name {e.name!r}")
            seen.add(e.name)
            if e.U.shape[1] != k or e.Y.shape[1] != n:
                raise InputError(
                    f"experiment {e.name}: {e.U.shape[1]} inputs x {e.Y.shape[1]} outputs, "
                    f"recording declares {k} x {n}"
                )
            unknown = set(e.excited) - set(self.inputs)
            if unknown:
                raise InputError(f"experiment {e.name}: excited inputs {sorted(unknown)} are not inputs")

    @functools.cached_property
    def input_ranges_v(self) -> FloatArray:
        """Per input, its largest peak-to-peak over the experiments, V (the reference of :meth:`moved_inputs`)."""
        return np.max([column_ranges(e.U) for e in self.experiments], axis=0)

    def moved_inputs(self, e: Experiment) -> tuple[str, ...]:
        """Names of the inputs that move in experiment ``e``, relative to each input's own range (any units).

        Parameters
        ----------
        e : Experiment
            One of the recording's experiments.

        Returns
        -------
        tuple of str
            See :func:`excited_inputs`.
        """
        return excited_inputs(e.U, self.inputs, ranges=self.input_ranges_v)

    @property
    def n_inputs(self) -> int:
        """Number of inputs k."""
        return len(self.inputs)

    @property
    def n_outputs(self) -> int:
        """Number of outputs n."""
        return len(self.outputs)

    @property
    def n_samples(self) -> int:
        """Number of samples of all experiments."""
        return sum(e.n_samples for e in self.experiments)

    def select(self, inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None) -> Recording:
        """The sub-recording on some inputs and outputs.

        Experiments in which a dropped input moves are dropped too (the
        sub-model could not explain them).

        Parameters
        ----------
        inputs, outputs : sequence of str, optional
            The names to keep, in the order wanted; default (or empty) all.

        Returns
        -------
        Recording

        Raises
        ------
        InputError
            A name the recording lacks, or no experiment left.
        """
        ins = tuple(inputs) if inputs else self.inputs
        outs = tuple(outputs) if outputs else self.outputs
        for label, want, have in (("inputs", ins, self.inputs), ("outputs", outs, self.outputs)):
            missing = [x for x in want if x not in have]
            if missing:
                raise InputError(
                    f"the recording has {label} {list(have)}; {', '.join(missing)} asked for "
                    f"({len(have)} {label} in the recording, {len(want)} requested)"
                )
        ji = [self.inputs.index(x) for x in ins]
        io = [self.outputs.index(x) for x in outs]
        dropped = [x for x in self.inputs if x not in ins]
        exps = []
        for e in self.experiments:
            moved = self.moved_inputs(e)
            if any(x in dropped for x in moved):
                continue
            exps.append(Experiment(e.name, e.t, e.U[:, ji], e.Y[:, io],
                                   excited=tuple(x for x in e.excited if x in ins), kind=e.kind, info=e.info,
                                   R=None if e.R is None else e.R[:, io], period_samples=e.period_samples))
        if not exps:
            raise InputError(f"no experiment keeps the inputs other than {list(ins)} at rest")
        return Recording(ins, outs, tuple(exps), self.source, self.seed, self.provenance, self.rig_config)

    def experiment(self, name: str) -> Experiment:
        """The experiment named ``name``.

        Parameters
        ----------
        name : str
            Its name.

        Returns
        -------
        Experiment

        Raises
        ------
        InputError
            No experiment of that name.
        """
        for e in self.experiments:
            if e.name == name:
                return e
        raise InputError(f"no experiment {name!r} (have: {', '.join(e.name for e in self.experiments)})")


EXCITED_REL_TOL = 0.01  # an input moves when its peak-to-peak exceeds 1 % of its own range in the recording


def excited_inputs(U: ArrayLike, names: tuple[str, ...], *, ranges: ArrayLike | None = None,
                   rel_tol: float = EXCITED_REL_TOL) -> tuple[str, ...]:
    """Names of the inputs that move in ``U`` (N, k) V.

    An input moves when its peak-to-peak exceeds ``rel_tol`` of ``ranges``
    (per input, in V: its largest peak-to-peak over the whole recording, see
    :attr:`Recording.input_ranges_v`), so the rule is the same whatever the
    unit or scale of each input.  Without ``ranges`` (one experiment alone),
    relative to the largest peak-to-peak of any input in ``U``.

    Parameters
    ----------
    U : array_like, shape (N, k)
        Inputs, V (or any unit, the same as ``ranges``).
    names : tuple of str
        Names of the k inputs.
    ranges : array_like, shape (k,), optional
        Reference range of each input, V.
    rel_tol : float
        Fraction of the range above which an input moves.

    Returns
    -------
    tuple of str
        The moving inputs' names, in input order.
    """
    ptp = column_ranges(U)
    ref = np.full(ptp.shape, float(ptp.max(initial=0.0))) if ranges is None else np.asarray(ranges, dtype=np.float64)
    return tuple(name for name, p, r in zip(names, ptp, ref) if p > 0 and p > rel_tol * r)


# --------------------------------------------------------------------------
# CDR block encoding (see SCHEMA_TEXT)
# --------------------------------------------------------------------------


def _encode_block(first: int, t: FloatArray, values: FloatArray) -> bytes:
    N, c = values.shape
    head = struct.pack("<III", first, c, N) + b"\x00" * 4  # offsets 0, 4, 8; pad to 16
    mid = struct.pack("<I", N * c) + b"\x00" * 4  # at 16 + 8N; pad to 24 + 8N
    return b"".join(
        (_CDR_HEADER, head, np.ascontiguousarray(t, "<f8").tobytes(), mid,
         np.ascontiguousarray(values, "<f8").tobytes())
    )


def _decode_block(data: bytes) -> tuple[int, FloatArray, FloatArray]:
    if len(data) < 4 + 16 or data[:4] != _CDR_HEADER:
        raise FormatError("a sample block is not little-endian CDR")
    body = memoryview(data)[4:]
    first, c, N = struct.unpack_from("<III", body, 0)
    off_mid = 16 + 8 * N
    if len(body) < off_mid + 8:
        raise FormatError("a sample block is truncated")
    (nv,) = struct.unpack_from("<I", body, off_mid)
    if nv != N * c or len(body) != off_mid + 8 + 8 * nv:
        raise FormatError("a sample block has inconsistent sizes")
    t = np.frombuffer(body, "<f8", count=N, offset=16)
    v = np.frombuffer(body, "<f8", count=nv, offset=off_mid + 8).reshape(N, c)
    return first, t, v


# --------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------


def write_recording(path: str | os.PathLike[str], rec: Recording) -> None:
    """Write ``rec`` to ``path`` (atomically: a failure leaves no file).

    Parameters
    ----------
    path : path-like
        The MCAP file to write (replaced if it exists).
    rec : Recording
        The recording.

    Returns
    -------
    None
    """
    from mcap.writer import CompressionType, Writer

    with atomic_output(path) as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"mbwpipe {__version__}")
        w.add_metadata(
            FORMAT_NAME,
            {
                "format": FORMAT_NAME,
                "version": str(FORMAT_VERSION),
                "mbwpipe_version": __version__,
                "source": rec.source,
                "seed": "" if rec.seed is None else str(int(rec.seed)),
                "inputs": json.dumps(list(rec.inputs)),
                "outputs": json.dumps(list(rec.outputs)),
                "provenance": json.dumps(rec.provenance, sort_keys=True),
            },
        )
        if rec.rig_config is not None:
            w.add_attachment(0, 0, "rig.toml", "application/toml", rec.rig_config.encode())
        schema_id = w.register_schema(SCHEMA_NAME, "ros2msg", SCHEMA_TEXT.encode())
        offset_ns = 0
        for e in rec.experiments:
            w.add_metadata(
                "mbwpipe.experiment",
                {
                    "name": e.name,
                    "n_samples": str(e.n_samples),
                    "excited": json.dumps(list(e.excited)),
                    "kind": e.kind,
                    "info": json.dumps(e.info, sort_keys=True),
                    "time_offset_ns": str(offset_ns),
                    "period_samples": str(e.period_samples),
                },
            )
            groups: tuple[tuple[str, tuple[str, ...], str, FloatArray], ...] = (
                ("u", rec.inputs, "V", e.U), ("y", rec.outputs, "µm", e.Y))
            if e.R is not None:
                groups += (("ref", rec.outputs, "µm", e.R),)
            chans = []
            for sig, cols, unit, _ in groups:
                chans.append(
                    w.register_channel(
                        f"/{e.name}/{sig}",
                        "cdr",
                        schema_id,
                        {"experiment": e.name, "signal": sig, "columns": json.dumps(list(cols)), "unit": unit},
                    )
                )
            for first in range(0, e.n_samples, BLOCK_SAMPLES):
                sl = slice(first, first + BLOCK_SAMPLES)
                log_ns = offset_ns + int(round((float(e.t[first]) - float(e.t[0])) * 1e9))
                for cid, (_, _, _, arr) in zip(chans, groups):
                    w.add_message(cid, log_ns, _encode_block(first, e.t[sl], arr[sl]), log_ns)
            offset_ns += int(round(e.duration_s * 1e9)) + 1_000_000_000
        w.finish()


# --------------------------------------------------------------------------
# reader
# --------------------------------------------------------------------------


def _check_header(meta: dict[str, str], path: Path) -> int:
    if meta.get("format") != FORMAT_NAME:
        raise FormatError(f"{path}: not an {FORMAT_NAME} file (format {meta.get('format')!r})")
    return check_version(path, "recording", meta.get("version", ""), FORMAT_VERSION)


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a recording, checking its format name and version.

    Parameters
    ----------
    path : path-like
        The MCAP file.

    Returns
    -------
    Recording

    Raises
    ------
    FormatError
        Missing, truncated or corrupt file, another format, or a newer version.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = Path(path)
    if not p.is_file():
        raise FormatError(f"{p}: no such recording")
    try:
        with open(p, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            try:
                summary = reader.get_summary()
            except Exception:
                summary = None
            if summary is None:
                raise FormatError(f"{p}: truncated or unfinished MCAP file (no summary section)")
            head: dict[str, str] | None = None
            exp_meta: list[dict[str, str]] = []
            for m in reader.iter_metadata():
                if m.name == FORMAT_NAME:
                    head = dict(m.metadata)
                elif m.name == "mbwpipe.experiment":
                    exp_meta.append(dict(m.metadata))
            if head is None:
                raise FormatError(f"{p}: MCAP file without an {FORMAT_NAME} metadata record: not an mbwpipe recording")
            version = _check_header(head, p)
            rig_config = None
            for a in reader.iter_attachments():
                if a.name == "rig.toml":
                    rig_config = bytes(a.data).decode()
            blocks: dict[tuple[str, str], list[tuple[int, FloatArray, FloatArray]]] = {}
            for _, channel, message in reader.iter_messages():
                md = channel.metadata
                key = (md.get("experiment", ""), md.get("signal", ""))
                blocks.setdefault(key, []).append(_decode_block(message.data))
    except FormatError:
        raise
    except (McapError, struct.error, OSError, ValueError, KeyError, EOFError) as exc:
        raise FormatError(f"{p}: corrupt recording ({exc.__class__.__name__}: {exc})") from None

    try:
        inputs = tuple(json.loads(head["inputs"]))
        outputs = tuple(json.loads(head["outputs"]))
        provenance = json.loads(head.get("provenance", "{}"))
        seed = int(head["seed"]) if head.get("seed") else None
        experiments = []
        for em in exp_meta:
            name = em["name"]
            parts = {}
            for sig in ("u", "y", "ref"):
                bl = sorted(blocks.get((name, sig), []), key=lambda b: b[0])
                if not bl and sig == "ref":
                    continue
                if not bl:
                    raise FormatError(f"{p}: experiment {name} has no '{sig}' samples")
                expect = 0
                for first, tb, _ in bl:
                    if first != expect:
                        raise FormatError(f"{p}: experiment {name}: missing samples at {expect}")
                    expect += tb.shape[0]
                if expect != int(em["n_samples"]):
                    raise FormatError(f"{p}: experiment {name}: {expect} samples, header says {em['n_samples']}")
                parts[sig] = (np.concatenate([b[1] for b in bl]), np.concatenate([b[2] for b in bl]))
            experiments.append(
                Experiment(
                    name=name,
                    t=parts["u"][0],
                    U=parts["u"][1],
                    Y=parts["y"][1],
                    excited=tuple(json.loads(em.get("excited", "[]"))),
                    kind=em.get("kind", ""),
                    info=json.loads(em.get("info", "{}")),
                    R=parts["ref"][1] if "ref" in parts else None,
                    period_samples=int(em["period_samples"]) if version >= 2 else 0,  # v1: not periodic
                )
            )
        return Recording(
            inputs=inputs,
            outputs=outputs,
            experiments=tuple(experiments),
            source=head.get("source", "lab"),
            seed=seed,
            provenance=provenance,
            rig_config=rig_config,
        )
    except FormatError:
        raise
    except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{p}: corrupt recording metadata ({exc})") from None
