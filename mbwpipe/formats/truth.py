"""The sealed truth of a blind scenario (``mbwpipe.truth``, JSON): writer and reader.

Format ``mbwpipe.truth`` version 2 (written by ``mbwpipe scenario``)::

    {
      "format": "mbwpipe.truth", "version": 2,
      "sealed": true, "note": "scorer only: ...", "mbwpipe_version": "...",
      "seed": 4, "campaign": "compound",
      "effects": [{"type": "creep", "variant": "output, 0.5/5/50 s", "axes": ["x"],
                   "magnitude": {"gain_per_decade": 0.012}}, ...],
      "rig_toml": "..."
    }

``effects`` lists every hidden effect (empty: none), each ``type`` an
effect type of :mod:`mbwpipe.effects`; ``rig_toml`` is the full rig the
recording was made on, effects included.  Version 1 held one effect
(``effect``, ``axes``, ``magnitude``; ``effect = "none"`` for none) and is
read as a one-campaign (``single``) version 2 file.  Only a scorer reads
this file: no diagnosing code imports this module.  Readers accept versions
up to ``FORMAT_VERSION`` and reject newer ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .._version import __version__
from ._document import JsonFormat

FORMAT_NAME = "mbwpipe.truth"
FORMAT_VERSION = 2
NOTE = "scorer only: no diagnosing code reads this file"


@dataclass(frozen=True, kw_only=True)
class Truth:
    """What a scenario withheld from its recording.

    Parameters
    ----------
    seed : int
        The scenario's seed.
    campaign : str
        ``single`` or ``compound`` (:mod:`mbwpipe.scenario`).
    effects : tuple of dict
        Every hidden effect: ``type``, ``variant``, ``axes`` (output names) and ``magnitude`` (one key, e.g.
        ``gain_per_decade``, in the effect's units).
    rig_toml : str
        The rig the recording was made on, effects included.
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
    campaign: str
    effects: tuple[dict[str, Any], ...]
    rig_toml: str

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        for e in self.effects:
            if not isinstance(e, dict) or not {"type", "variant", "axes", "magnitude"} <= set(e) or not e["axes"]:
                raise ValueError("each effect needs type, variant, magnitude and at least one axis")

    @property
    def types(self) -> tuple[str, ...]:
        """The types of the hidden effects, in order."""
        return tuple(str(e["type"]) for e in self.effects)


def _from_v1(body: dict[str, Any]) -> dict[str, Any]:
    """A version 1 truth (one effect) as version 2."""
    out = {k: v for k, v in body.items() if k not in ("effect", "axes", "magnitude")}
    effect = body.get("effect")
    hidden = [] if effect == "none" else [{"type": effect, "variant": "default", "axes": body.get("axes", []),
                                          "magnitude": body.get("magnitude", {})}]
    out["campaign"] = "single"
    out["effects"] = hidden
    return out


TRUTH = JsonFormat(Truth, FORMAT_NAME, FORMAT_VERSION, "truth", upgrades={1: _from_v1})
truth_document = TRUTH.document
write_truth = TRUTH.write
read_truth = TRUTH.read
