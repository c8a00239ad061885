"""The sealed truth of a blind scenario (``mbwpipe.truth``, JSON): writer and reader.

Format ``mbwpipe.truth`` version 1 (written by ``mbwpipe scenario``)::

    {
      "format": "mbwpipe.truth", "version": 1, "mbwpipe_version": "...",
      "sealed": true, "note": "scorer only: ...",
      "seed": 4, "effect": "creep", "axes": ["x"], "magnitude": {"gain_per_decade": 0.012},
      "rig_toml": "..."
    }

``effect`` is ``none`` or an effect type of :mod:`mbwpipe.effects`;
``rig_toml`` is the full rig the recording was made on, effect included.
Only a scorer reads this file: no diagnosing code imports this module.
Readers accept versions up to ``FORMAT_VERSION`` and reject newer ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .. import __version__
from ._document import JsonFormat

FORMAT_NAME = "mbwpipe.truth"
FORMAT_VERSION = 1
NOTE = "scorer only: no diagnosing code reads this file"


@dataclass(frozen=True, kw_only=True)
class Truth:
    """What a scenario withheld from its recording.

    Parameters
    ----------
    seed : int
        The scenario's seed.
    effect : str
        ``none`` or the effect's type.
    axes : tuple of str
        The outputs it acts on (empty for ``none``).
    magnitude : dict
        The drawn magnitude, one key (e.g. ``gain_per_decade``), in the effect's units.
    rig_toml : str
        The rig the recording was made on, effect included.
    sealed : bool
        Always true: a marker for people reading the file.
    note : str
        Who may read the file.
    mbwpipe_version : str
        The version that drew the scenario.
    """

    sealed: bool = True
    note: str = NOTE
    mbwpipe_version: str = __version__
    seed: int
    effect: str
    axes: tuple[str, ...]
    magnitude: dict[str, Any]
    rig_toml: str

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if (self.effect == "none") != (not self.axes):
            raise ValueError("an effect acts on at least one axis, none on no axis")


TRUTH = JsonFormat(Truth, FORMAT_NAME, FORMAT_VERSION, "truth")
truth_document = TRUTH.document
write_truth = TRUTH.write
read_truth = TRUTH.read
