"""ingest: lab exports (one file per experiment, or periodic arrays) into one recording."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._choices import ArraySplit
from ._io import sha256_file
from ._periods import detect_period
from ._version import __version__
from .errors import InputError
from .formats.lab import LabExperiment, LabOptions, read_lab_file, read_periodic_arrays
from .formats.recording import Experiment, Recording, excited_inputs


def ingest(paths: Sequence[str | os.PathLike[str]], options: LabOptions | None = None, *,
           period: int | None = None) -> Recording:
    """Read lab files into a recording (``source = "lab"``).

    All files must have the same input and output names; each file becomes
    one experiment named by its stem.  What was excited is read from the
    inputs themselves, and so is the period when none is given.

    Parameters
    ----------
    paths : sequence of path-like
        The lab files (CSV, .mat, .npz, .npy; see :mod:`mbwpipe.formats.lab`).
    options : LabOptions, optional
        Renames, units, sample rate, column names (default: the convention).
    period : int, optional
        Samples of one period of every experiment (0: not periodic).  None:
        detected per experiment from its excited inputs
        (:func:`mbwpipe._periods.detect_period`).

    Returns
    -------
    Recording

    Raises
    ------
    InputError
        No files, files with other input or output names, two files with
        the same stem, data that do not fit the convention, or an
        experiment that is not a whole number of ``period`` samples.
    FormatError
        A file that is missing, unreadable or of an unknown type.
    """
    if not paths:
        raise InputError("no input files given")
    opts = options or LabOptions()
    labs = []
    files = []
    for path in paths:
        labs.append((path, read_lab_file(path, opts)))
        files.append({"path": Path(path).name, "sha256": sha256_file(path)})
    return _recording(labs, files, opts, period, {})


def ingest_arrays(pairs: Sequence[tuple[str | os.PathLike[str], str | os.PathLike[str]]],
                  options: LabOptions | None = None, *, split: ArraySplit = "realisation",
                  period: int | None = None) -> Recording:
    """Read pairs of periodic multisine arrays (N, channel, realisation, period) into a recording.

    Parameters
    ----------
    pairs : sequence of (path-like, path-like)
        The inputs' and outputs' ``.npy`` files of each group, in the
        recording's order (:func:`mbwpipe.formats.lab.read_periodic_arrays`).
    options : LabOptions, optional
        Units, renames and the sample rate (required), Hz.
    split : {"realisation", "period"}
        One experiment per realisation (its periods back to back) or per
        realisation and period; the period is N either way.
    period : int, optional
        Samples of one period of every experiment, overriding N (0: not
        periodic); None: N, from the arrays' layout.

    Returns
    -------
    Recording

    Raises
    ------
    InputError
        No pairs, arrays of a wrong or mismatched shape, pairs with other
        channel counts than the first, repeated names, no sample rate, or an
        experiment that is not a whole number of ``period`` samples.
    FormatError
        A file that is missing, unreadable or not a .npy file.
    """
    if not pairs:
        raise InputError("no array pairs given")
    opts = options or LabOptions()
    labs = []
    files = []
    for u_path, y_path in pairs:
        for lab in read_periodic_arrays(u_path, y_path, opts, split=split):
            labs.append((u_path, lab))
        files += [{"path": Path(p).name, "sha256": sha256_file(p)} for p in (u_path, y_path)]
    return _recording(labs, files, opts, period, {"split": split})


def _period_of(lab: LabExperiment, U_excited: np.ndarray, period: int | None) -> int:
    """The period of one experiment: the one given, the layout's, or the one its excited inputs repeat with."""
    N = lab.t.shape[0]
    if period is not None:
        if period and N % period:
            raise InputError(f"experiment {lab.name}: {N} samples are not a whole number of periods of "
                             f"{period} samples")
        return period
    if lab.period_samples:
        return lab.period_samples
    return detect_period(U_excited) if U_excited.shape[1] else 0


def _recording(labs: list[tuple[Any, LabExperiment]], files: list[dict[str, str]], opts: LabOptions,
               period: int | None, extra: dict[str, Any]) -> Recording:
    """The recording of the experiments read; each one's excited inputs and period found."""
    if period is not None and (isinstance(period, bool) or period < 0):
        raise InputError(f"the period must be a whole number of samples >= 0, got {period!r}")
    inputs, outputs = labs[0][1].inputs, labs[0][1].outputs
    names: set[str] = set()
    for path, lab in labs:
        if (lab.inputs, lab.outputs) != (inputs, outputs):
            raise InputError(
                f"{path}: inputs {list(lab.inputs)} / outputs {list(lab.outputs)} differ from the first file's "
                f"{list(inputs)} / {list(outputs)}"
            )
        if lab.name in names:
            raise InputError(f"{path}: a second experiment named {lab.name!r} (file stems must differ)")
        names.add(lab.name)
    ranges = np.max([np.ptp(lab.U, axis=0) for _, lab in labs], axis=0)  # each input's own range: any unit works
    exps = []
    for _, lab in labs:
        excited = excited_inputs(lab.U, inputs, ranges=ranges)
        cols = [inputs.index(x) for x in excited]
        exps.append(Experiment(lab.name, lab.t, lab.U, lab.Y, excited=excited, kind="lab",
                               period_samples=_period_of(lab, lab.U[:, cols], period)))
    return Recording(
        inputs=inputs,
        outputs=outputs,
        experiments=tuple(exps),
        source="lab",
        seed=None,
        provenance={
            "stage": "ingest",
            "mbwpipe_version": __version__,
            "files": files,
            "options": {
                "rename": dict(opts.rename),
                "input_unit": opts.input_unit,
                "output_unit": opts.output_unit,
                "sample_rate_hz": opts.sample_rate_hz,
                "columns": list(opts.columns) if opts.columns else None,
                "period_samples": period,
            } | extra,
        },
    )
