"""Rig scenarios for blind tests: unmodelled effects drawn from a seed, their truth sealed apart.

A scenario is the paper's tube (the noise-only rig, its model entries
perturbed by a few %) plus hidden effects.  Two campaigns:

``single`` (:func:`draw`)
    With equal chances, no effect or one effect in the rig's default form,
    on a random non-empty set of axes with a random magnitude (log-uniform
    over a physically plausible range, see :data:`RANGES`).
``compound`` (:func:`draw_compound`)
    0 to 3 library effects at once (:data:`COMPOUND_COUNTS`), each on its
    own random axes and magnitude and in a form drawn from at least two
    documented variants (:data:`VARIANTS`: creep on the input path or on the
    output, other time constants or the log law; one or two modes, with or
    without the amplifier; even parts of the input or the output, quadratic
    or cubic; ramp, settling or polynomial drift), so that most scenarios
    use a form no diagnosis candidate mirrors exactly; and, with chance
    :data:`OPEN_SET_CHANCE`, an open-set effect alone or beside them.

``play`` (mechanical backlash) and ``sensor`` (a nonlinear sensor) are
outside the diagnosis library on purpose: the open-set cases, which must
never get a known name.

The recording made from a scenario carries neither the effect nor the rig
file that names it (its ``rig_config`` is left empty, its provenance says
only ``scenario``); the truth goes to a separate JSON file (format
``mbwpipe.truth``, ``"sealed": true``) that only a scorer may read.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, get_args

import numpy as np

from ._effect_names import LIBRARY as LIBRARY, OPEN_SET as OPEN_SET
from ._version import __version__
from .characterize import characterize
from .errors import InputError
from .formats.recording import Recording
from .formats.rig import RigConfig, load_rig, parse_rig
from .formats.truth import Truth
from ._choices import Campaign as Campaign  # the command line's names

CHOICES = ("none", *LIBRARY, "play")  # the single campaign's draws (its sensor-free choice set is kept)
CAMPAIGNS: tuple[str, ...] = get_args(Campaign)
COMPOUND_COUNTS = (0.15, 0.3, 0.35, 0.2)  # chances of 0, 1, 2 and 3 library effects in a compound scenario
OPEN_SET_CHANCE = 0.2


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _two_modes(rng: np.random.Generator) -> dict[str, Any]:
    f = _log_uniform(rng, 500.0, 1200.0)
    return {"mode_hz": f, "amplifier_hz": 0.0, "mode2_hz": f * float(rng.uniform(2.2, 3.2)),
            "damping2": float(rng.uniform(0.01, 0.05)), "weight2": float(rng.uniform(0.2, 0.4))}


#: Per effect type, its variants: (name, the drawn keys of its ``[[effects]]`` table, the magnitude's key).
#: Magnitudes are log-uniform over plausible ranges (the single campaign's :data:`RANGES` where they overlap).
VARIANTS: dict[str, tuple[tuple[str, Callable[[np.random.Generator], dict[str, Any]], str], ...]] = {
    "creep": (
        ("input, 0.1-100 s", lambda r: {"gain_per_decade": _log_uniform(r, 0.008, 0.02)}, "gain_per_decade"),
        ("input, 0.5/5/50 s", lambda r: {"gain_per_decade": _log_uniform(r, 0.008, 0.02),
                                          "time_constants_s": [0.5, 5.0, 50.0]}, "gain_per_decade"),
        ("output, 0.5/5/50 s", lambda r: {"gain_per_decade": _log_uniform(r, 0.008, 0.02), "driver": "output",
                                           "time_constants_s": [0.5, 5.0, 50.0]}, "gain_per_decade"),
        ("log law", lambda r: {"gain_per_decade": _log_uniform(r, 0.008, 0.02), "law": "log"}, "gain_per_decade"),
    ),
    "dynamics": (
        ("one mode", lambda r: {"mode_hz": _log_uniform(r, 500.0, 1700.0), "amplifier_hz": 0.0}, "mode_hz"),
        ("two modes", _two_modes, "mode_hz"),
        ("mode and amplifier", lambda r: {"mode_hz": _log_uniform(r, 500.0, 1700.0),
                                          "amplifier_hz": _log_uniform(r, 1500.0, 4000.0)}, "mode_hz"),
    ),
    "asymmetry": (
        ("input, quadratic", lambda r: {"even_fraction": _log_uniform(r, 0.02, 0.08)}, "even_fraction"),
        ("output, quadratic", lambda r: {"even_fraction": _log_uniform(r, 0.02, 0.08), "driver": "output"},
         "even_fraction"),
        ("input, cubic", lambda r: {"even_fraction": _log_uniform(r, 0.03, 0.1), "power": 3}, "even_fraction"),
    ),
    "drift": (
        ("ramp", lambda r: {"rate_um_per_s": _log_uniform(r, 0.002, 0.01), "settle_um": 0.0, "signed": False},
         "rate_um_per_s"),
        ("settling", lambda r: {"rate_um_per_s": 0.0, "settle_um": _log_uniform(r, 0.1, 0.4),
                                "settle_s": float(r.uniform(10.0, 60.0)), "signed": False}, "settle_um"),
        ("polynomial", lambda r: {"rate_um_per_s": 0.001, "settle_um": 0.0, "signed": False,
                                  "poly_um": [_log_uniform(r, 0.1, 0.4), float(r.uniform(-0.2, 0.2))]}, "poly_um"),
    ),
    "play": (("play", lambda r: {"half_width_um": _log_uniform(r, 0.1, 0.4)}, "half_width_um"),),
    "sensor": (("cubic", lambda r: {"cubic_fraction": _log_uniform(r, 0.02, 0.06)}, "cubic_fraction"),),
}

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
    effects : tuple of dict, optional
        Compound scenarios: every hidden effect (``type``, ``variant``, ``axes``, ``magnitude``); then
        ``effect``, ``axes`` and ``magnitude`` describe the first one (``none`` when there is none).
    campaign : str
        ``single`` or ``compound``.
    """

    seed: int
    effect: str
    axes: tuple[str, ...]
    magnitude: dict[str, Any]
    rig_text: str
    effects: tuple[dict[str, Any], ...] | None = None
    campaign: str = "single"

    @property
    def hidden(self) -> tuple[dict[str, Any], ...]:
        """Every hidden effect: ``type``, ``variant``, ``axes`` (output names) and ``magnitude``."""
        if self.effects is not None:
            return self.effects
        if self.effect == "none":
            return ()
        return ({"type": self.effect, "variant": "default", "axes": list(self.axes), "magnitude": self.magnitude},)

    def truth(self) -> Truth:
        """The sealed truth of the scenario (format ``mbwpipe.truth``), for a scorer only."""
        return Truth(seed=self.seed, campaign=self.campaign, effects=self.hidden, rig_toml=self.rig_text)


def _static_base(base: str) -> RigConfig:
    """The base rig of a scenario: its matrices are perturbed in its text, so a rig with a dynamic model is refused."""
    cfg = load_rig(base)
    if cfg.model is not None or cfg.model_source:
        raise InputError(f"rig {cfg.name}: a scenario perturbs a static rig's [model] matrices; this rig's model is "
                         f"{'dynamic' if cfg.model is not None else 'from a parameter file'}")
    return cfg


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
        A negative seed, or a ``base`` rig with a dynamic model or a ``[model] params`` file.
    FormatError
        A ``base`` that is no rig (:func:`mbwpipe.formats.rig.load_rig`).
    """
    if int(seed) < 0:
        raise InputError(f"seed must be >= 0, got {seed}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5CE7A210]))
    cfg = _static_base(base)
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


def draw_compound(seed: int, *, base: str = "pt230_94_noise", perturb: float = 0.03) -> Scenario:
    """The compound scenario of ``seed``: 0 to 3 library effects in drawn forms, maybe an open-set one.

    Parameters
    ----------
    seed : int
        The scenario's seed, >= 0; the same seed gives the same scenario.
    base : str, optional
        The rig the scenario starts from (built-in name or rig file).
    perturb : float, optional
        Relative standard deviation of the Gaussian perturbation of each entry of D, A, B and Gamma.

    Returns
    -------
    Scenario
        Its ``effects`` list every hidden effect; the rig applies them in the order of :data:`LIBRARY`, the
        open-set one last.

    Raises
    ------
    InputError
        A negative seed, or a ``base`` rig with a dynamic model or a ``[model] params`` file.
    """
    if int(seed) < 0:
        raise InputError(f"seed must be >= 0, got {seed}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xC0315EED]))
    cfg = _static_base(base)
    text = _perturbed(cfg.text, rng, perturb)
    outs = list(cfg.outputs)
    count = int(rng.choice(len(COMPOUND_COUNTS), p=COMPOUND_COUNTS))
    kinds = [str(k) for k in rng.choice(LIBRARY, size=count, replace=False)]
    if rng.uniform() < OPEN_SET_CHANCE:
        kinds.append(str(rng.choice(OPEN_SET)))
    kinds.sort(key=lambda k: (LIBRARY + OPEN_SET).index(k))
    hidden: list[dict[str, Any]] = []
    for kind in kinds:
        variant, make, key = VARIANTS[kind][int(rng.integers(len(VARIANTS[kind])))]
        n_axes = int(rng.integers(1, len(outs) + 1))
        axes = sorted((str(a) for a in rng.choice(outs, size=n_axes, replace=False)), key=outs.index)
        table = make(rng)
        text += _effect_table(kind, axes, table)
        hidden.append({"type": kind, "variant": variant, "axes": axes, "magnitude": {key: table[key]}})
    first = hidden[0] if hidden else None
    return Scenario(int(seed), first["type"] if first else "none", tuple(first["axes"]) if first else (),
                    dict(first["magnitude"]) if first else {}, text, tuple(hidden), "compound")


def _effect_table(kind: str, axes: list[str], table: dict[str, Any]) -> str:
    """An ``[[effects]]`` table as TOML text."""
    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    lines = ["", "[[effects]]", f'type = "{kind}"', f"axes = {value(list(axes))}"]
    lines += [f"{k} = {value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def draw_campaign(seed: int, campaign: str) -> Scenario:
    """The scenario of ``seed`` in a campaign of :data:`CAMPAIGNS` (:func:`draw` or :func:`draw_compound`).

    Parameters
    ----------
    seed : int
        The scenario's seed, >= 0.
    campaign : str
        ``single`` or ``compound``.

    Returns
    -------
    Scenario

    Raises
    ------
    InputError
        An unknown campaign or a negative seed.
    """
    if campaign not in CAMPAIGNS:
        raise InputError(f"campaign must be one of {', '.join(CAMPAIGNS)}, got {campaign!r}")
    return draw(seed) if campaign == "single" else draw_compound(seed)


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
