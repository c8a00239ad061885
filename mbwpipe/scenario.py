"""Rig scenarios for blind tests: an unmodelled effect drawn from a seed, its truth sealed apart.

A scenario is the paper's tube (the noise-only rig, its model entries
perturbed by a few %) plus, with equal chances, no effect or one effect on
a random non-empty set of axes with a random magnitude (log-uniform over a
physically plausible range, see :data:`RANGES`).  ``play`` (mechanical
backlash) is outside the diagnosis library on purpose: the open-set case.

The recording made from a scenario carries neither the effect nor the rig
file that names it (its ``rig_config`` is left empty, its provenance says
only ``scenario``); the truth goes to a separate JSON file (format
``mbwpipe.truth``, ``"sealed": true``) that only a scorer may read.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import __version__
from .characterize import characterize
from .errors import InputError
from .formats.recording import Recording
from .formats.rig import load_rig, parse_rig
from .formats.truth import Truth

LIBRARY = ("creep", "dynamics", "asymmetry", "drift")
OPEN_SET = ("play",)
CHOICES = ("none", *LIBRARY, *OPEN_SET)

#: (key, low, high) of the drawn magnitude per effect, log-uniform; the rest at the effect's defaults.
RANGES: dict[str, tuple[str, float, float]] = {
    "creep": ("gain_per_decade", 0.005, 0.02),  # PI: 1-2 %/decade; down to half the low end
    "dynamics": ("mode_hz", 500.0, 1700.0),  # first bending mode with and without tip mass
    "asymmetry": ("even_fraction", 0.02, 0.08),  # 1-4 % of range at ±200 V
    "drift": ("rate_um_per_s", 0.002, 0.01),  # 0.1-0.6 µm per minute
    "play": ("half_width_um", 0.1, 0.4),
}


@dataclass(frozen=True)
class Scenario:
    """A blind-test scenario: a perturbed rig and the effect (if any) it hides.

    Parameters
    ----------
    seed : int
        The seed it was drawn from (also the seed of the rig's noise).
    effect : str
        ``none``, a library effect (:data:`LIBRARY`) or an open-set one (:data:`OPEN_SET`).
    axes : tuple of str
        The outputs the effect acts on, in the rig's order (empty for ``none``).
    magnitude : dict
        The drawn magnitude, one key of :data:`RANGES` in the effect's units
        (empty for ``none``).
    rig_text : str
        The rig file (TOML): the perturbed model and the effect's table.
    """

    seed: int
    effect: str
    axes: tuple[str, ...]
    magnitude: dict[str, Any]
    rig_text: str

    def truth(self) -> Truth:
        """The sealed truth of the scenario (format ``mbwpipe.truth``), for a scorer only."""
        return Truth(seed=self.seed, effect=self.effect, axes=self.axes, magnitude=self.magnitude,
                     rig_toml=self.rig_text)


def _perturbed(text: str, rng: np.random.Generator, rel: float) -> str:
    cfg = parse_rig(text)
    p = cfg.params
    lines = []
    for name, M in (("D", p.D), ("A", p.A), ("B", p.B), ("Gamma", p.Gamma)):
        M2 = M * (1 + rel * rng.standard_normal(M.shape))
        rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in M2)
        lines.append(f"{name} = [{rows}]")
    head = text[: text.index("[model]")]
    tail = text[text.index("[model]"):]
    body_end = tail.find("\n[", 1)
    rest = tail[body_end:] if body_end >= 0 else ""
    return head + "[model]   # perturbed from the paper's Eq. 22-23\n" + "\n".join(lines) + "\n" + rest


def draw(seed: int, *, base: str = "pt230_94_noise", perturb: float = 0.03,
         choices: tuple[str, ...] = CHOICES) -> Scenario:
    """The scenario of ``seed``: which effect (or none), on which axes, how strong.

    Parameters
    ----------
    seed : int
        The scenario's seed, >= 0; the same seed gives the same scenario.
    base : str, optional
        The rig the scenario starts from (built-in name or rig file).
    perturb : float, optional
        Relative standard deviation of the Gaussian perturbation of each
        entry of D, A, B and Gamma.
    choices : tuple of str, optional
        The effects drawn from, with equal chances: ``none`` or keys of
        :data:`RANGES`.

    Returns
    -------
    Scenario
        The effect on a random non-empty set of axes, its magnitude
        log-uniform over :data:`RANGES`.

    Raises
    ------
    InputError
        A negative seed.
    FormatError
        A ``base`` that is no rig (:func:`mbwpipe.formats.rig.load_rig`).
    """
    if int(seed) < 0:
        raise InputError(f"seed must be >= 0, got {seed}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5CE7A210]))
    cfg = load_rig(base)
    text = _perturbed(cfg.text, rng, perturb)
    effect = str(choices[int(rng.integers(len(choices)))])
    if effect == "none":
        return Scenario(int(seed), effect, (), {}, text)
    outs = list(cfg.outputs)
    count = int(rng.integers(1, len(outs) + 1))
    axes = tuple(sorted((str(a) for a in rng.choice(outs, size=count, replace=False)), key=outs.index))
    key, lo, hi = RANGES[effect]
    value = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    table = f'\n[[effects]]\ntype = "{effect}"\naxes = {list(axes)!r}\n{key} = {value!r}\n'.replace("'", '"')
    if effect == "dynamics":
        table += "amplifier_hz = 0.0\n"
    if effect == "drift":
        table += "signed = false\n"
    return Scenario(int(seed), effect, axes, {key: value}, text + table)


def record(scenario: Scenario, *, suite: str = "standard") -> Recording:
    """The recording of a scenario, with the effect withheld (no rig file, provenance without it).

    Parameters
    ----------
    scenario : Scenario
        The scenario to record (noise seeded by its seed).
    suite : str, optional
        The protocol suite (:mod:`mbwpipe.protocols`).

    Returns
    -------
    Recording
        The simulated recording, ``rig_config`` empty.

    Raises
    ------
    InputError
        An unknown suite, or an effect table the effects refuse.
    FormatError
        A ``rig_text`` that is no valid rig.
    """
    rec = characterize(parse_rig(scenario.rig_text), suite=suite, seed=scenario.seed)
    return Recording(rec.inputs, rec.outputs, rec.experiments, source="simulated", seed=scenario.seed,
                     provenance={"stage": "scenario", "mbwpipe_version": __version__, "suite": suite,
                                 "scenario_seed": scenario.seed},
                     rig_config=None)
