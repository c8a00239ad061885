"""The diagnosis file (``mbwpipe.gap``, JSON): what diagnose found, its writer and its reader.

Format ``mbwpipe.gap`` version 3 (written by :func:`mbwpipe.diagnose.diagnose`)::

    {
      "format": "mbwpipe.gap", "version": 3, "mbwpipe_version": "...",
      "inputs": [...], "outputs": [...],
      "verdict": {"effect": ..., "effects": [...], "forms": {EFFECT: FORM}, "effect_axes": {EFFECT: [...]},
                  "axes": [...], ...},
      "candidates": {NAME: {"status", "best_form", "explained_fraction", "chosen_form", ...}},
      "attribution": {"classical_excess_power_over_noise", "shares": {EFFECT: share}, "remaining_share",
                      "method"},
      "where": {"segments", "frequency_bands_hz", "band_rms_um", "rate_bins_v_per_s", "rate_rms_um",
                "noise_floor_um"},
      "heldout": {"rms_before_um", "rms_after_um", "shrinkage", "overall", "records", "note",
                  "noise_floor_um", "excess_before_um", "excess_after_um", "excess_shrinkage", ...},
      "method": {...}, "augmented": {"effects": [...], "note": ...}, "provenance": {...},
      "periodic": {"path", "model", "fit_records", "heldout_records", "sample_rate_hz", "dynamics",
                   "remainder": {"levels": {LEVEL: {OUTPUT: {"rms_um", "variance_share", ...}}},
                                 "level_exponent", "structured", "note"}}
    }

``periodic`` is present only for a recording of periodic multisines (:mod:`mbwpipe.diagnose.periodic`): its
``where`` holds the noise floor only, and its ``dynamics`` candidate is the MIMO dynamic structure.

RMS in µm, rates in V/s, bands in Hz.  The ``heldout`` excess figures (the RMS beyond the noise
floor) are optional for readers: gap files of version 2 written without them read all the same.  Readers accept versions up to
``FORMAT_VERSION`` and reject newer ones and files without the keys every
version has.

Version 2 is version 3 without ``periodic``: it reads unchanged (:func:`_from_v2`), and a diagnosis without the
periodic section is still written as version 2 (:data:`PLAIN_VERSION`).

Version 1 (one or two effects, one form each, no attribution) is read through
:func:`_from_v1`: every effect acts on the verdict's axes, in the one form
version 1 had, and there is no attribution.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from .._version import __version__
from ._document import JsonFormat, document, write_document

FORMAT_NAME = "mbwpipe.gap"
FORMAT_VERSION = 3
V1_FORMS = {"creep": "input", "dynamics": "one mode", "asymmetry": "input, quadratic",
            "drift": "ramp and settling"}  # the one form of each effect in version 1


@dataclass(frozen=True, kw_only=True)
class Gap:
    """A diagnosis: where the classical model misses, which effect, how far it shrinks.

    Parameters
    ----------
    inputs, outputs : tuple of str
        Input and output names of the diagnosed recording.
    verdict : dict
        ``effect`` (the dominant one), ``effects``, ``axes`` and the figures behind them.
    candidates : dict
        Per candidate effect: its status and the fraction of the excess residual power it explains.
    attribution : dict or None
        The share of the classical model's excess residual power each found effect accounts for, and the
        share that remains (None: a version-1 file).
    where : dict
        The classical residual by segment class, frequency band and rate, and the noise floor (µm).
    heldout : dict
        Held-out RMS before and after the chosen effects (µm, % of range) and the shrinkage.
    method : dict
        The test and its thresholds.
    augmented : dict
        The chosen effects with their fitted parameters.
    provenance : dict or None
        The recording and parameter files (names, SHA-256), when written by the command line.
    periodic : dict or None
        The periodic multisine path's figures: the dynamic candidate and the remainder per output and level
        (None: the segment-class path, and every file before version 3).
    mbwpipe_version : str
        The version that wrote the diagnosis.
    """

    mbwpipe_version: str = __version__
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    verdict: dict[str, Any]
    candidates: dict[str, Any]
    attribution: dict[str, Any] | None = None
    where: dict[str, Any]
    heldout: dict[str, Any]
    method: dict[str, Any]
    augmented: dict[str, Any]
    provenance: dict[str, Any] | None = None
    periodic: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.verdict, dict) or "effect" not in self.verdict:
            raise ValueError("no verdict.effect")
        for name in ("candidates", "where", "heldout", "method", "augmented"):
            if not isinstance(getattr(self, name), dict):
                raise ValueError(f"{name} must be an object")


def _from_v1(body: dict[str, Any]) -> dict[str, Any]:
    """A version-1 diagnosis as version 2: the forms of version 1, every effect on the verdict's axes."""
    out = dict(body)
    verdict = dict(body.get("verdict", {}))
    found = [e for e in verdict.get("effects", []) if e in V1_FORMS]
    verdict.setdefault("forms", {e: V1_FORMS[e] for e in found})
    verdict.setdefault("effect_axes", {e: list(verdict.get("axes", [])) for e in found})
    out["verdict"] = verdict
    return out


def _from_v2(body: dict[str, Any]) -> dict[str, Any]:
    """A version-2 diagnosis as version 3: the same, without the periodic path's figures."""
    return dict(body)


GAP = JsonFormat(Gap, FORMAT_NAME, FORMAT_VERSION, "diagnosis", upgrades={1: _from_v1, 2: _from_v2})
#: The version of a diagnosis without the periodic path's section, written as such files have always been.
PLAIN_VERSION = 2
read_gap = GAP.read


def _version_of(gap: Gap) -> int:
    return FORMAT_VERSION if gap.periodic is not None else PLAIN_VERSION


def gap_document(gap: Gap) -> dict[str, Any]:
    """The JSON document of a diagnosis: version 3 with a ``periodic`` section, else version 2 (unchanged).

    Parameters
    ----------
    gap : Gap
        The diagnosis.

    Returns
    -------
    dict
        Ready for :func:`mbwpipe._io.to_json`.
    """
    return document(gap, FORMAT_NAME, _version_of(gap))


def write_gap(path: str | os.PathLike[str], gap: Gap) -> None:
    """Write a diagnosis atomically (:func:`gap_document`): a failure leaves no partial file.

    Parameters
    ----------
    path : path-like
        The file to write (.json).
    gap : Gap
        The diagnosis.

    Returns
    -------
    None
    """
    write_document(path, gap, FORMAT_NAME, _version_of(gap))
