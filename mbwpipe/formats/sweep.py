"""The compensator's sweep over perturbed plants (``mbwpipe.sweep``, JSON): its writer and its reader.

Format ``mbwpipe.sweep`` version 1 (written by :func:`mbwpipe.sweep.sweep`)::

    {
      "format": "mbwpipe.sweep", "version": 1, "mbwpipe_version": "...",
      "provenance": {"params": NAME, "params_sha256": "...", ...},
      "rig": NAME or "model" (the bare model: no noise, no effects),
      "compensator": "bouc-wen", "reference": "triangles",
      "plants": N, "spread": S, "distribution": "uniform", "seed": SEED,
      "nominal": {"hysteresis": {OUT: pct}, "coupling": {"OUT<-IN": pct}},
      "summary": {"hysteresis": {OUT: {"nominal", "median", "p5", "p95", "min", "max", "n"}},
                  "coupling": {...}},
      "per_plant": [{"hysteresis": {OUT: pct}, "coupling": {KEY: pct}}, ...]
    }

Figures are Table I's "after" ratios in % (h/H and H_cpl/H, :func:`mbwpipe.evaluate.evaluate`), None
where a ratio could not be formed (and left out of the summary, whose ``n`` counts the plants used).
The file holds no wall-clock time: the same inputs and seed give the same bytes.  Readers accept
versions up to ``FORMAT_VERSION`` and reject newer ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .._version import __version__
from ._document import JsonFormat

FORMAT_NAME = "mbwpipe.sweep"
FORMAT_VERSION = 1
GROUPS = ("hysteresis", "coupling")


@dataclass(frozen=True, kw_only=True)
class SweepResult:
    """Table I's "after" figures of one compensator on plants perturbed around its parameters.

    Parameters
    ----------
    provenance : dict
        The parameter file's name and SHA-256, and the options.
    rig : str
        The rig around each plant's core (``model``: the bare model, no noise, no effects).
    compensator : str
        The compensator, built from the unperturbed parameters (``bouc-wen``).
    reference : str
        The reference set run on every plant (``triangles``: one axis at a time).
    plants : int
        Number of perturbed plants, >= 1.
    spread : float
        Relative half-width of the perturbation of each entry of D, A, B and Gamma (0.1: ±10 %).
    distribution : str
        How each entry's factor ``1 + spread * u`` is drawn (``uniform``: u uniform on [-1, 1]).
    seed : int
        Seed of the perturbations' generator.
    nominal : dict
        The figures on the unperturbed plant (``hysteresis``, ``coupling``: ratio in % per transfer).
    summary : dict
        Per group and transfer: ``nominal``, ``median``, ``p5``, ``p95``, ``min``, ``max`` (%) and ``n``.
    per_plant : tuple of dict
        Each plant's figures, in the order they were drawn.
    mbwpipe_version : str
        The version that ran the sweep.
    """

    mbwpipe_version: str = __version__
    provenance: dict[str, Any]
    rig: str
    compensator: str
    reference: str
    plants: int
    spread: float
    distribution: str
    seed: int
    nominal: dict[str, Any]
    summary: dict[str, Any]
    per_plant: tuple[dict[str, Any], ...]

    def __post_init__(self) -> None:
        if self.plants < 1 or len(self.per_plant) != self.plants:
            raise ValueError(f"{len(self.per_plant)} plants listed for plants = {self.plants}")
        if not self.spread >= 0:
            raise ValueError(f"spread must be >= 0, got {self.spread}")
        for what in (self.nominal, self.summary, *self.per_plant):
            if not isinstance(what, dict) or set(what) != set(GROUPS):
                raise ValueError(f"figures need exactly the groups {', '.join(GROUPS)}")


SWEEP = JsonFormat(SweepResult, FORMAT_NAME, FORMAT_VERSION, "sweep")
sweep_document = SWEEP.document
write_sweep = SWEEP.write
read_sweep = SWEEP.read
