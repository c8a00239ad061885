"""Lab exports: CSV, MATLAB .mat and NumPy .npy/.npz files of one experiment each.

Column convention (all three formats)
-------------------------------------
- ``t``: time in s (or give a sample rate instead);
- ``u_<name>``: input ``<name>`` in V (or ``input_unit``);
- ``y_<name>``: output ``<name>`` in µm (or ``output_unit``).

``rename`` maps other column names onto these (``{"Ux": "u_x", "time": "t"}``).

- CSV: a header row, one column each; ``#`` starts a comment line.
- .mat (v5-v7; v7.3 is HDF5 and not read): either variables ``t``, ``U``
  (N x k), ``Y`` (N x n) and optionally ``inputs`` / ``outputs`` (names), or
  one vector variable per column as in CSV.
- .npz: the same keys as .mat.  .npy: a structured array whose fields are
  the columns, or a plain 2-D array whose columns are named by ``columns``.

The number of inputs and outputs comes from the data; the file stem names
the experiment.  :func:`lab_csv` writes a CSV file of this convention (V, µm,
s, floats at full precision), which reads back as it was written.

Periodic arrays (:func:`read_periodic_arrays`)
----------------------------------------------
A pair of .npy files ``U.npy``, ``Y.npy`` of periodic multisine records,
each of shape ``(N, channel, realisation, period)``: N samples a period, k
input (n output) channels, R realisations, P periods (the layout of the
nonlinearbenchmark.org fine steering mirror data).  No time: the sample
rate gives it.  Their columns are named ``u_u1..u_uk`` and ``y_y1..y_yn``
(``rename`` maps them); the pair's name is the stem of ``U.npy`` without a
leading ``u_``.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .._choices import ArraySplit
from ..errors import FormatError, InputError
from .recording import Recording

FloatArray = NDArray[np.float64]

INPUT_UNITS = {"V": 1.0, "mV": 1e-3, "kV": 1e3}
OUTPUT_UNITS = {"um": 1.0, "µm": 1.0, "micron": 1.0, "nm": 1e-3, "mm": 1e3, "m": 1e6}
SUFFIXES = (".csv", ".txt", ".mat", ".npz", ".npy")


@dataclass(frozen=True)
class LabOptions:
    """How to read lab exports.

    Parameters
    ----------
    rename : mapping of str to str
        Column renames applied first (``{"Ux": "u_x"}``).
    input_unit : {"V", "mV", "kV"}
        Unit of the inputs in the files (converted to V).
    output_unit : {"um", "µm", "micron", "nm", "mm", "m"}
        Unit of the outputs in the files (converted to µm).
    sample_rate_hz : float, optional
        Used when the file has no time column (t = q / rate), Hz.
    columns : sequence of str, optional
        Names of the columns of a plain 2-D .npy array.

    Raises
    ------
    InputError
        An unknown unit, or a sample rate that is not a positive number.
    """

    rename: Mapping[str, str] = field(default_factory=dict)
    input_unit: str = "V"
    output_unit: str = "um"
    sample_rate_hz: float | None = None
    columns: Sequence[str] | None = None

    def __post_init__(self) -> None:
        if self.input_unit not in INPUT_UNITS:
            raise InputError(f"input unit {self.input_unit!r} not one of {', '.join(INPUT_UNITS)}")
        if self.output_unit not in OUTPUT_UNITS:
            raise InputError(f"output unit {self.output_unit!r} not one of {', '.join(OUTPUT_UNITS)}")
        if self.sample_rate_hz is not None and not (np.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0):
            raise InputError("sample rate must be a positive number of Hz")


@dataclass(frozen=True)
class LabExperiment:
    """One file's content in the mbwpipe convention: t (N,) s, U (N, k) V, Y (N, n) µm.

    Parameters
    ----------
    name : str
        Experiment name (from the file stem, :func:`experiment_name`).
    t : ndarray, shape (N,)
        Times, s, strictly increasing.
    U : ndarray, shape (N, k)
        Inputs, V.
    Y : ndarray, shape (N, n)
        Outputs, µm.
    inputs, outputs : tuple of str
        Names of the k inputs and n outputs.
    period_samples : int
        Samples of one period when the file's layout says the record is
        periodic (:func:`read_periodic_arrays`); 0: the file does not say.
    """

    name: str
    t: FloatArray
    U: FloatArray
    Y: FloatArray
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    period_samples: int = 0


def experiment_name(path: Path) -> str:
    """The file stem, with characters other than letters, digits, ``_ - .`` replaced by ``_``.

    Parameters
    ----------
    path : pathlib.Path
        The file.

    Returns
    -------
    str
        The name (``experiment`` if nothing is left).
    """
    return re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem) or "experiment"


def _sample(i: int) -> str:
    """Where sample ``i`` (from 0) of a file without lines stands, as its reader counts."""
    return f"sample {i + 1}, counting from 1"


def _columns_from_table(cols: Mapping[str, FloatArray], path: Path, opts: LabOptions,
                        where: Callable[[int], str] = _sample) -> LabExperiment:
    cols = {opts.rename.get(k, k): v for k, v in cols.items()}
    u_names = [k for k in cols if k.startswith("u_") and len(k) > 2]
    y_names = [k for k in cols if k.startswith("y_") and len(k) > 2]
    found = ", ".join(cols) or "none"
    if not u_names:
        raise InputError(f"{path}: no input columns u_<name> (columns found: {found}); rename the input columns to u_<name>")
    if not y_names:
        raise InputError(f"{path}: no output columns y_<name> (columns found: {found}); rename the output columns to y_<name>")
    U = np.column_stack([np.asarray(cols[k], dtype=np.float64).reshape(-1) for k in u_names])
    Y = np.column_stack([np.asarray(cols[k], dtype=np.float64).reshape(-1) for k in y_names])
    t = cols.get("t")
    return _finish(path, opts, None if t is None else np.asarray(t, dtype=np.float64).reshape(-1), U, Y,
                   tuple(k[2:] for k in u_names), tuple(k[2:] for k in y_names), where)


def _finish(path: Path, opts: LabOptions, t: FloatArray | None, U: FloatArray, Y: FloatArray,
            inputs: tuple[str, ...], outputs: tuple[str, ...],
            where: Callable[[int], str] = _sample) -> LabExperiment:
    if U.ndim != 2 or Y.ndim != 2 or U.shape[0] != Y.shape[0]:
        raise InputError(f"{path}: inputs {U.shape} and outputs {Y.shape} do not have the same number of samples")
    N = U.shape[0]
    if t is None:
        if opts.sample_rate_hz is None:
            raise InputError(f"{path}: no time column 't'; give the sample rate or rename a column to t")
        t = np.arange(N, dtype=np.float64) / opts.sample_rate_hz
    if t.shape[0] != N:
        raise InputError(f"{path}: time has {t.shape[0]} samples, signals {N}")
    for label, arr in (("time", t), ("inputs", U), ("outputs", Y)):
        bad = ~np.isfinite(arr.reshape(N, -1)).all(axis=1)
        if bad.any():
            raise InputError(f"{path}: {label} has NaN or missing values (first at {where(int(np.argmax(bad)))})")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise InputError(f"{path}: time is not strictly increasing (at {where(int(np.argmax(dt <= 0)) + 1)})")
    return LabExperiment(
        name=experiment_name(path),
        t=t,
        U=U * INPUT_UNITS[opts.input_unit],
        Y=Y * OUTPUT_UNITS[opts.output_unit],
        inputs=inputs,
        outputs=outputs,
    )


def _csv_header(path: Path) -> list[str]:
    """The column names of a CSV file as written (pandas renames a repeated name to ``name.1``)."""
    import csv

    try:
        with open(path, encoding="utf-8", newline="") as fh:
            for row in csv.reader(fh, skipinitialspace=True):
                if row and not row[0].lstrip().startswith("#"):
                    return [c.strip() for c in row]
    except UnicodeDecodeError:
        return []  # pandas reports it
    return []


def _csv_data_lines(path: Path) -> list[int]:
    """The line of the file (from 1, the header and comments counted) of each data row, as pandas reads them.

    pandas skips a line that is blank or starts with ``#``; the first line it keeps is the header.
    """
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            kept = [n for n, line in enumerate(fh, start=1) if line.strip() and not line.startswith("#")]
    except UnicodeDecodeError:
        return []
    return kept[1:]


def _csv_line(path: Path, n_rows: int) -> Callable[[int], str]:
    """Where data row ``i`` (from 0) of a CSV file of ``n_rows`` rows stands, as a user finds it in the file.

    The file's lines are read again only to name a place in an error message.
    """

    def where(i: int) -> str:
        lines = _csv_data_lines(path)
        if len(lines) == n_rows and i < n_rows:  # otherwise a quoted line break: rows, not lines
            return f"line {lines[i]} of the file, counting from 1 with the header and comments"
        return f"data row {i + 1} below the header, counting from 1"

    return where


def _read_csv(path: Path, opts: LabOptions) -> LabExperiment:
    import pandas as pd

    try:
        df = pd.read_csv(path, comment="#", skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: not a readable CSV file ({str(exc).splitlines()[0]})") from None
    header = _csv_header(path)
    twice = sorted({c for c in header if header.count(c) > 1})
    if twice:
        raise InputError(f"{path}: column {twice[0]!r} appears {header.count(twice[0])} times in the header")
    df.columns = [str(c).strip() for c in df.columns]
    where = _csv_line(path, len(df))
    cols = {}
    for c in df.columns:
        series = pd.to_numeric(df[c], errors="coerce")
        if series.isna().any() and not df[c].isna().any():
            bad = int(np.argmax(series.isna().to_numpy()))
            raise InputError(f"{path}: column {c!r} has a non-numeric value at {where(bad)}")
        cols[c] = series.to_numpy(dtype=np.float64)
    return _columns_from_table(cols, path, opts, where)


def _names(value: object) -> tuple[str, ...]:
    arr = np.asarray(value, dtype=object).reshape(-1)
    out = []
    for v in arr:
        while isinstance(v, np.ndarray):
            v = v.reshape(-1)[0] if v.size else ""
        out.append(str(v).strip())
    return tuple(out)


def _from_mapping(d: Mapping[str, object], path: Path, opts: LabOptions) -> LabExperiment:
    d = {opts.rename.get(k, k): v for k, v in d.items() if not k.startswith("__")}
    if "U" in d and "Y" in d:
        U = np.asarray(d["U"], dtype=np.float64)
        Y = np.asarray(d["Y"], dtype=np.float64)
        U = U[:, None] if U.ndim == 1 else U
        Y = Y[:, None] if Y.ndim == 1 else Y
        if U.shape[0] != Y.shape[0] and U.shape[1] == Y.shape[1]:
            U, Y = U.T, Y.T  # MATLAB users often store channels in rows
        k, n = U.shape[1], Y.shape[1]
        inputs = _names(d["inputs"]) if "inputs" in d else tuple(f"u{j + 1}" for j in range(k))
        outputs = _names(d["outputs"]) if "outputs" in d else tuple(f"y{i + 1}" for i in range(n))
        if len(inputs) != k or len(outputs) != n:
            raise InputError(f"{path}: {k} inputs / {n} outputs but {len(inputs)} / {len(outputs)} names")
        t = np.asarray(d["t"], dtype=np.float64).reshape(-1) if "t" in d else None
        return _finish(path, opts, t, U, Y, inputs, outputs)
    cols = {}
    for key, v in d.items():
        arr = np.asarray(v)
        if arr.dtype.kind in "fiu" and arr.size > 1 and arr.squeeze().ndim == 1:
            cols[key] = arr.astype(np.float64).reshape(-1)
    return _columns_from_table(cols, path, opts)


def _read_mat(path: Path, opts: LabOptions) -> LabExperiment:
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    try:
        d = loadmat(path)
    except NotImplementedError:
        raise FormatError(f"{path}: MATLAB v7.3 (HDF5) files are not supported; save with -v7") from None
    except (MatReadError, ValueError, TypeError, OSError) as exc:
        raise FormatError(f"{path}: not a readable .mat file ({exc})") from None
    return _from_mapping(d, path, opts)


def _read_numpy(path: Path, opts: LabOptions) -> LabExperiment:
    try:
        obj = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise FormatError(f"{path}: not a readable NumPy file ({exc})") from None
    if isinstance(obj, np.lib.npyio.NpzFile):
        with obj:
            return _from_mapping({k: obj[k] for k in obj.files}, path, opts)
    arr = obj
    if arr.dtype.names:
        return _columns_from_table({nm: arr[nm] for nm in arr.dtype.names}, path, opts)
    if arr.ndim != 2:
        raise InputError(f"{path}: a plain .npy must be 2-D (samples x columns), got shape {arr.shape}")
    if not opts.columns:
        raise InputError(f"{path}: a plain .npy array needs its column names (e.g. t, u_x, y_x, ...)")
    if len(opts.columns) != arr.shape[1]:
        raise InputError(f"{path}: {arr.shape[1]} columns but {len(opts.columns)} names given")
    return _columns_from_table({nm: arr[:, c] for c, nm in enumerate(opts.columns)}, path, opts)


def read_lab_file(path: str | os.PathLike[str], opts: LabOptions | None = None) -> LabExperiment:
    """Read one lab export (format from the file suffix).

    Parameters
    ----------
    path : path-like
        A ``.csv``, ``.txt``, ``.mat``, ``.npz`` or ``.npy`` file.
    opts : LabOptions, optional
        Renames, units, sample rate, column names (default: the convention).

    Returns
    -------
    LabExperiment

    Raises
    ------
    FormatError
        A missing or unreadable file, an unknown suffix, or MATLAB v7.3.
    InputError
        Content that does not fit the convention: no input or output
        columns, no time and no sample rate, NaN, time not increasing,
        repeated or non-numeric columns, mismatched lengths.
    """
    p = Path(path)
    opts = opts or LabOptions()
    if not p.is_file():
        raise FormatError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix in (".csv", ".txt"):
        return _read_csv(p, opts)
    if suffix == ".mat":
        return _read_mat(p, opts)
    if suffix in (".npz", ".npy"):
        return _read_numpy(p, opts)
    raise FormatError(f"{p}: unknown lab file type {suffix!r} (known: {', '.join(SUFFIXES)})")


def _load_array(path: Path) -> NDArray[np.float64]:
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    if path.suffix.lower() != ".npy":
        raise FormatError(f"{path}: a periodic array is a .npy file, got {path.suffix!r}")
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise FormatError(f"{path}: not a readable NumPy file ({exc})") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.names or arr.dtype.kind not in "fiu":
        raise InputError(f"{path}: a periodic array must be a plain numeric array")
    return np.asarray(arr, dtype=np.float64)


def read_periodic_arrays(u_path: str | os.PathLike[str], y_path: str | os.PathLike[str],
                         opts: LabOptions | None = None, *, split: ArraySplit = "realisation",
                         ) -> list[LabExperiment]:
    """Read a pair of periodic multisine arrays (N, channel, realisation, period) into experiments.

    Parameters
    ----------
    u_path, y_path : path-like
        The inputs' and the outputs' ``.npy`` files, shapes (N, k, R, P) and
        (N, n, R, P), in ``opts.input_unit`` and ``opts.output_unit``.
    opts : LabOptions
        Units, renames and the sample rate (required), Hz.
    split : {"realisation", "period"}
        ``realisation``: one experiment per realisation, its P periods back
        to back (N P samples), named ``<name>_r<r>``; ``period``: one per
        realisation and period (N samples), named ``<name>_r<r>_p<p>`` (r and
        p from 1).  Either way period_samples = N, and t = q / rate with q the
        sample's index in its realisation, continuous across the periods.

    Returns
    -------
    list of LabExperiment
        R (or R P) experiments, realisation by realisation.

    Raises
    ------
    FormatError
        A missing or unreadable file, or not a .npy file.
    InputError
        Arrays that are not 4-D, U and Y differing in N, R or P, no sample
        rate, NaN, or a split that is neither.
    """
    opts = opts or LabOptions()
    up, yp = Path(u_path), Path(y_path)
    if split not in ("realisation", "period"):
        raise InputError(f"split must be realisation or period, got {split!r}")
    u, y = _load_array(up), _load_array(yp)
    for p, arr in ((up, u), (yp, y)):
        if arr.ndim != 4:
            raise InputError(f"{p}: a periodic array has shape (N, channel, realisation, period), got {arr.shape}")
    for axis, what in ((0, "samples a period N"), (2, "realisations R"), (3, "periods P")):
        if u.shape[axis] != y.shape[axis]:
            raise InputError(f"{up} {u.shape} and {yp} {y.shape} differ in their {what}")
    for p, arr in ((up, u), (yp, y)):
        bad = ~np.isfinite(arr)
        if bad.any():
            q, c, r, per = (int(i) + 1 for i in np.unravel_index(int(np.argmax(bad)), arr.shape))
            raise InputError(f"{p}: NaN or infinite value at sample {q}, channel {c}, realisation {r}, period {per} "
                             "(counting from 1)")
    if opts.sample_rate_hz is None:
        raise InputError(f"{up}: periodic arrays have no time; give the sample rate")
    N, k, R, P = u.shape
    n = y.shape[1]
    stem = experiment_name(up)
    stem = stem[2:] if stem.startswith("u_") and len(stem) > 2 else stem
    out = []
    for r in range(R):
        if split == "realisation":
            parts = [(f"{stem}_r{r + 1}", 0, np.concatenate(u[:, :, r, :].transpose(2, 0, 1)),
                      np.concatenate(y[:, :, r, :].transpose(2, 0, 1)))]
        else:
            parts = [(f"{stem}_r{r + 1}_p{p + 1}", p * N, u[:, :, r, p], y[:, :, r, p]) for p in range(P)]
        for name, first, U, Y in parts:
            cols = {"t": (first + np.arange(U.shape[0], dtype=np.float64)) / opts.sample_rate_hz}
            cols |= {f"u_u{j + 1}": U[:, j] for j in range(k)} | {f"y_y{i + 1}": Y[:, i] for i in range(n)}
            e = _columns_from_table(cols, up, opts)
            out.append(LabExperiment(name, e.t, e.U, e.Y, e.inputs, e.outputs, period_samples=N))
    return out
def lab_csv(t: FloatArray, U: FloatArray, Y: FloatArray, inputs: Sequence[str], outputs: Sequence[str]) -> bytes:
    """The text of one experiment as a CSV file of the convention: a header ``t,u_<input>...,y_<output>...``.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Times, s.
    U : ndarray, shape (N, k)
        Inputs, V.
    Y : ndarray, shape (N, n)
        Outputs, µm.
    inputs, outputs : sequence of str
        Names of the k inputs and n outputs.

    Returns
    -------
    bytes
        UTF-8 CSV text, one row per sample, floats at full precision (``repr``): :func:`read_lab_file`
        reads back the same numbers.

    Raises
    ------
    InputError
        Shapes that do not match the times and the names.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    U = np.asarray(U, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if U.shape != (t.size, len(inputs)) or Y.shape != (t.size, len(outputs)):
        raise InputError(f"need U ({t.size}, {len(inputs)}) and Y ({t.size}, {len(outputs)}), got {U.shape}, {Y.shape}")
    buf = io.StringIO()
    buf.write(",".join(["t", *(f"u_{x}" for x in inputs), *(f"y_{y}" for y in outputs)]) + "\n")
    for row in np.column_stack([t, U, Y]).tolist():
        buf.write(",".join(map(repr, row)) + "\n")
    return buf.getvalue().encode()


def lab_csv_path(directory: str | os.PathLike[str], experiment: str) -> Path:
    """The CSV file of an experiment in a folder, named after it: ``DIR/<experiment>.csv`` (its stem names it again).

    Parameters
    ----------
    directory : path-like
        The folder.
    experiment : str
        The experiment's name.

    Returns
    -------
    pathlib.Path
    """
    return Path(directory) / f"{experiment}.csv"


def recording_csvs(recording: Recording, directory: str | os.PathLike[str]) -> list[tuple[Path, bytes]]:
    """Each experiment of a recording as a CSV file of the convention, named after it: ``DIR/<experiment>.csv``.

    Parameters
    ----------
    recording : Recording
        The recording (inputs in V, outputs in µm).
    directory : path-like
        The folder of the files.

    Returns
    -------
    list of (pathlib.Path, bytes)
        Each file and its text (:func:`lab_csv`), in the recording's order, for the caller to write
        (all or none, as the stages write several files); ingesting them gives the
        recording's experiments again.
    """
    return [(lab_csv_path(directory, e.name), lab_csv(e.t, e.U, e.Y, recording.inputs, recording.outputs))
            for e in recording.experiments]
