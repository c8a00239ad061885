"""Reference files (CSV) for the compensator, and command exports (CSV).

Reference CSV: a column ``t`` (s) and one column ``y_<output>`` (µm) per
output of the model, nothing else; ``#`` starts a comment line.

Command export CSV: ``t`` (s) and one column ``u_<input>`` (V) per input,
one row per reference sample, written with full float precision.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .._io import write_bytes_atomic
from ..errors import FormatError, InputError
from .lab import experiment_name

FloatArray = NDArray[np.float64]


def read_reference_csv(path: str | os.PathLike[str], outputs: Sequence[str]) -> tuple[str, FloatArray, FloatArray]:
    """(name, t (N,) s, R (N, n) µm) from a reference CSV for a model with outputs ``outputs``.

    Parameters
    ----------
    path : path-like
        The CSV file.
    outputs : sequence of str
        The model's output names; the file must have exactly their ``y_`` columns.

    Returns
    -------
    name : str
        From the file stem.
    t : ndarray, shape (N,)
        Times, s.
    R : ndarray, shape (N, n)
        The reference, µm, columns in the order of ``outputs``.

    Raises
    ------
    FormatError
        A missing or unreadable file.
    InputError
        No ``t`` column, ``y_`` columns that do not match ``outputs``,
        non-numeric, NaN or missing values, fewer than 2 samples, or time
        not strictly increasing.
    """
    import pandas as pd

    p = Path(path)
    if not p.is_file():
        raise FormatError(f"{p}: no such reference file")
    try:
        df = pd.read_csv(p, comment="#", skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise FormatError(f"{p}: not a readable CSV file ({str(exc).splitlines()[0]})") from None
    df.columns = [str(c).strip() for c in df.columns]
    have = [c[2:] for c in df.columns if c.startswith("y_")]
    if "t" not in df.columns:
        raise InputError(f"{p}: the reference needs a time column 't' (s)")
    missing = [o for o in outputs if o not in have]
    extra = [o for o in have if o not in outputs]
    if missing or extra:
        raise InputError(
            f"{p}: reference columns {['y_' + h for h in have]} do not match the model's outputs {list(outputs)}"
            + (f" (missing {', '.join('y_' + m for m in missing)})" if missing else "")
            + (f" (unknown {', '.join('y_' + e for e in extra)})" if extra else "")
        )
    try:
        t = df["t"].to_numpy(dtype=np.float64)
        R = np.column_stack([df[f"y_{o}"].to_numpy(dtype=np.float64) for o in outputs])
    except (ValueError, TypeError):
        raise InputError(f"{p}: non-numeric values in the reference") from None
    if t.size < 2:
        raise InputError(f"{p}: the reference needs at least 2 samples")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(R))):
        raise InputError(f"{p}: the reference has NaN or missing values")
    if np.any(np.diff(t) <= 0):
        raise InputError(f"{p}: time is not strictly increasing")
    return experiment_name(p), t, R


def command_csv(t: FloatArray, U: FloatArray, inputs: Sequence[str]) -> bytes:
    """The text of a command export: a header ``t, u_<input>...``, then one row per sample.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Times, s.
    U : ndarray, shape (N, k)
        Command voltages, V.
    inputs : sequence of str
        Names of the k inputs.

    Returns
    -------
    bytes
        UTF-8 CSV text, floats at full precision (``repr``).
    """
    buf = io.StringIO()
    buf.write(",".join(["t", *(f"u_{x}" for x in inputs)]) + "\n")
    for row in np.column_stack([t, U]):
        buf.write(",".join(repr(float(v)) for v in row) + "\n")
    return buf.getvalue().encode()


def write_command_csv(path: str | os.PathLike[str], t: FloatArray, U: FloatArray, inputs: Sequence[str]) -> None:
    """Write command voltages ``U`` (N, k) V at times ``t`` (N,) s atomically.

    Parameters
    ----------
    path : path-like
        The CSV file to write.
    t : ndarray, shape (N,)
        Times, s.
    U : ndarray, shape (N, k)
        Command voltages, V.
    inputs : sequence of str
        Names of the k inputs.

    Returns
    -------
    None

    Raises
    ------
    InputError
        Shapes that do not match.
    """
    if U.ndim != 2 or U.shape[1] != len(inputs) or U.shape[0] != t.shape[0]:
        raise InputError("commands must be (N, k) with N times and k input names")
    write_bytes_atomic(path, command_csv(t, U, inputs))
