"""ingest: lab exports (one file per experiment) into one recording."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from ._version import __version__
from ._io import sha256_file
from .errors import InputError
from .formats.lab import LabOptions, read_lab_file
from .formats.recording import Experiment, Recording, excited_inputs


def ingest(paths: Sequence[str | os.PathLike[str]], options: LabOptions | None = None) -> Recording:
    """Read lab files into a recording (``source = "lab"``).

    All files must have the same input and output names; each file becomes
    one experiment named by its stem.  What was excited is read from the
    inputs themselves.

    Parameters
    ----------
    paths : sequence of path-like
        The lab files (CSV, .mat, .npz, .npy; see :mod:`mbwpipe.formats.lab`).
    options : LabOptions, optional
        Renames, units, sample rate, column names (default: the convention).

    Returns
    -------
    Recording

    Raises
    ------
    InputError
        No files, files with other input or output names, two files with
        the same stem, or data that do not fit the convention.
    FormatError
        A file that is missing, unreadable or of an unknown type.
    """
    if not paths:
        raise InputError("no input files given")
    opts = options or LabOptions()
    exps: list[Experiment] = []
    inputs: tuple[str, ...] | None = None
    outputs: tuple[str, ...] | None = None
    files = []
    for path in paths:
        lab = read_lab_file(path, opts)
        if inputs is None:
            inputs, outputs = lab.inputs, lab.outputs
        elif (lab.inputs, lab.outputs) != (inputs, outputs):
            raise InputError(
                f"{path}: inputs {list(lab.inputs)} / outputs {list(lab.outputs)} differ from the first file's "
                f"{list(inputs)} / {list(outputs or ())}"
            )
        if any(e.name == lab.name for e in exps):
            raise InputError(f"{path}: a second experiment named {lab.name!r} (file stems must differ)")
        exps.append(Experiment(lab.name, lab.t, lab.U, lab.Y, kind="lab"))
        files.append({"path": Path(path).name, "sha256": sha256_file(path)})
    assert inputs is not None and outputs is not None
    ranges = np.max([np.ptp(e.U, axis=0) for e in exps], axis=0)  # each input's own range: any unit works
    exps = [replace(e, excited=excited_inputs(e.U, inputs, ranges=ranges)) for e in exps]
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
            },
        },
    )
