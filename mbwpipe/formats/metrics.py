"""The metrics file (``mbwpipe.metrics``, JSON): the figures of evaluate, its writer and its reader.

Format ``mbwpipe.metrics`` version 1 (written by :func:`mbwpipe.evaluate.evaluate`)::

    {
      "format": "mbwpipe.metrics", "version": 1, "mbwpipe_version": "...",
      "inputs": [...], "outputs": [...], "definitions": "...",
      "before": {"hysteresis": {OUT: {"h_um", "H_um", "ratio_pct", "experiment"}},
                 "coupling": {"OUT<-IN": {"H_cpl_um", "H_um", "ratio_pct", "experiment"}}},
      "after": {COMPENSATOR: <same as before, abscissa y_ref>},
      "tracking": {REFERENCE: {COMPENSATOR: {OUT: {"rms_um", "max_um", "ref_range_um", "rms_pct", "max_pct"}}}},
      "loop_closure": {REFERENCE: {...}}, "saturated_samples": {RUN: count},
      "table1": [{"measure", "transfer", "paper_before_pct", "ours_before_pct", ...}],
      "recordings": [{"name", "sha256", "source"}]
    }

Every section after ``definitions`` is optional (left out when the
recordings do not give it).  Ratios are in %, lengths in µm.  Readers accept
versions up to ``FORMAT_VERSION`` and reject newer ones.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from .. import __version__
from ._document import document, read_document, write_document

FORMAT_NAME = "mbwpipe.metrics"
FORMAT_VERSION = 1


@dataclass(frozen=True, kw_only=True)
class Metrics:
    """The figures of one evaluation (see the module docstring for each section).

    Parameters
    ----------
    inputs, outputs : tuple of str
        Input and output names of the evaluated recordings.
    definitions : str
        How the figures are defined (paper section, binning).
    before, after, tracking, loop_closure, saturated_samples : dict or None
        The sections of the format; ``None`` when not measured.
    table1 : tuple of dict or None
        Table I of the paper beside ours (3-axis x, y, z recordings only).
    recordings : tuple of dict or None
        Name, SHA-256 and source of each evaluated file.
    mbwpipe_version : str
        The version that wrote the figures.
    """

    mbwpipe_version: str = __version__
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    definitions: str
    before: dict[str, Any] | None = None
    after: dict[str, Any] | None = None
    tracking: dict[str, Any] | None = None
    loop_closure: dict[str, Any] | None = None
    saturated_samples: dict[str, int] | None = None
    table1: tuple[dict[str, Any], ...] | None = None
    recordings: tuple[dict[str, Any], ...] | None = None

    def __post_init__(self) -> None:
        if not all(isinstance(n, str) for n in (*self.inputs, *self.outputs)):
            raise ValueError("inputs and outputs must be names")
        for name in ("before", "after", "tracking", "loop_closure", "saturated_samples"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), dict):
                raise ValueError(f"{name} must be an object")


def metrics_document(m: Metrics) -> dict[str, Any]:
    """The JSON document of ``m`` (format ``FORMAT_NAME``, version ``FORMAT_VERSION``).

    Parameters
    ----------
    m : Metrics
        The contents.

    Returns
    -------
    dict
        Ready for :func:`mbwpipe._io.to_json`.
    """
    return document(m, FORMAT_NAME, FORMAT_VERSION)


def write_metrics(path: str | os.PathLike[str], m: Metrics) -> None:
    """Write a metrics file atomically: a failure leaves no partial file.

    Parameters
    ----------
    path : path-like
        The file to write (.json).
    m : Metrics
        The contents.
    """
    write_document(path, m, FORMAT_NAME, FORMAT_VERSION)


def read_metrics(path: str | os.PathLike[str]) -> Metrics:
    """Read and validate a metrics file.

    Parameters
    ----------
    path : path-like
        The file (.json).

    Returns
    -------
    Metrics

    Raises
    ------
    FormatError
        Not a metrics file, a newer version, or missing/unknown keys.
    """
    return read_document(Metrics, path, FORMAT_NAME, FORMAT_VERSION, "metrics")
