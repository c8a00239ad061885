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

from dataclasses import dataclass
from typing import Any

from .. import __version__
from ._document import JsonFormat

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


BLIND = JsonFormat(BlindResult, FORMAT_NAME, FORMAT_VERSION, "blind-check")
blind_document = BLIND.document
write_blind = BLIND.write
read_blind = BLIND.read
