"""The blind-check file (``mbwpipe.blind``, JSON): scores and trials, its writer and its reader.

Format ``mbwpipe.blind`` version 1 (written by :func:`mbwpipe.blind.blind`)::

    {
      "format": "mbwpipe.blind", "version": 1, "mbwpipe_version": "...",
      "suite": "standard", "seeds": [FIRST, LAST],
      "score": {"trials", "accuracy", "false_alarms_on_none", "n_none", "per_effect", "confusion",
                "heldout_shrinkage": {"median", "quartiles", "values"}, "smallest_detected"},
      "trials": [{"seed", "truth": {"effect", "axes", "magnitude"},
                  "verdict": {"effect", "effects", "axes"}, "right", "heldout_shrinkage_truth_axes"}]
    }

Fractions are in [0, 1].  The file holds no wall-clock time: the same
trials give the same bytes.  Readers accept versions up to
``FORMAT_VERSION`` and reject newer ones.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from .. import __version__
from ._document import document, read_document, write_document

FORMAT_NAME = "mbwpipe.blind"
FORMAT_VERSION = 1


@dataclass(frozen=True, kw_only=True)
class BlindResult:
    """A blind check of the diagnosis: its score and every trial.

    Parameters
    ----------
    suite : str
        The protocol suite each scenario was recorded with.
    seeds : tuple of int
        First and last scenario seed.
    score : dict
        Accuracy, false alarms on ``none``, confusion matrix, held-out shrinkage, smallest effects detected.
    trials : tuple of dict
        Per scenario: its seed, the truth, the verdict, whether it is right, the held-out shrinkage.
    mbwpipe_version : str
        The version that ran the check.
    """

    mbwpipe_version: str = __version__
    suite: str
    seeds: tuple[int, int]
    score: dict[str, Any]
    trials: tuple[dict[str, Any], ...]

    def __post_init__(self) -> None:
        if len(self.seeds) != 2 or self.seeds[0] > self.seeds[1]:
            raise ValueError(f"seeds must be [first, last], got {list(self.seeds)}")
        if len(self.trials) != self.seeds[1] - self.seeds[0] + 1:
            raise ValueError(f"{len(self.trials)} trials for seeds {self.seeds[0]}-{self.seeds[1]}")
        if not isinstance(self.score, dict) or "trials" not in self.score:
            raise ValueError("no score")


def blind_document(b: BlindResult) -> dict[str, Any]:
    """The JSON document of ``b`` (format ``FORMAT_NAME``, version ``FORMAT_VERSION``).

    Parameters
    ----------
    b : BlindResult
        The contents.

    Returns
    -------
    dict
        Ready for :func:`mbwpipe._io.to_json`.
    """
    return document(b, FORMAT_NAME, FORMAT_VERSION)


def write_blind(path: str | os.PathLike[str], b: BlindResult) -> None:
    """Write a blind-check file atomically: a failure leaves no partial file.

    Parameters
    ----------
    path : path-like
        The file to write (.json).
    b : BlindResult
        The contents.
    """
    write_document(path, b, FORMAT_NAME, FORMAT_VERSION)


def read_blind(path: str | os.PathLike[str]) -> BlindResult:
    """Read and validate a blind-check file.

    Parameters
    ----------
    path : path-like
        The file (.json).

    Returns
    -------
    BlindResult

    Raises
    ------
    FormatError
        Not a blind-check file, a newer version, or missing/unknown keys.
    """
    return read_document(BlindResult, path, FORMAT_NAME, FORMAT_VERSION, "blind-check")
