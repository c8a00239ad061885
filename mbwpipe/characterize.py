"""characterize: run a protocol suite on a simulated rig, giving a recording."""

from __future__ import annotations

import zlib

import numpy as np

from ._progress import Progress
from ._version import __version__
from .errors import InputError
from .formats.recording import Experiment, Recording
from .formats.rig import RigConfig
from .protocols import SUITE_VERSION, get_suite
from .rig import SimulatedRig


def experiment_rng(seed: int, name: str) -> np.random.Generator:
    """The generator of one experiment: fixed by the seed and the experiment's name.

    Adding or removing an experiment does not change the noise of the others.

    Parameters
    ----------
    seed : int
        The recording's seed, >= 0.
    name : str
        The experiment's name.

    Returns
    -------
    numpy.random.Generator

    Raises
    ------
    InputError
        A negative seed.
    """
    if int(seed) < 0:
        raise InputError(f"seed must be >= 0, got {seed}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(name.encode())]))


def characterize(
    config: RigConfig,
    *,
    suite: str = "paper",
    seed: int | None = None,
    amplitude_v: float = 200.0,
    progress: Progress | None = None,
) -> Recording:
    """Run suite ``suite`` on the rig ``config``.

    Parameters
    ----------
    config : RigConfig
        The simulated rig.
    suite : str
        Name of the protocol suite (see :mod:`mbwpipe.protocols`).
    seed : int, optional
        Seed of the sensor noise and effects; default the rig file's seed.
    amplitude_v : float
        Peak voltage of the major loops, V (minor loops take half).
    progress : Progress, optional
        Called with each experiment's name before it runs, and the experiments done of all
        (:class:`mbwpipe._progress.Progress`).

    Returns
    -------
    Recording
        One experiment per protocol step, ``source = "simulated"``, with the
        rig file's text (and, for a rig whose model comes from a parameter
        file, that file's path and SHA-256 in the provenance's ``rig_model``).

    Raises
    ------
    InputError
        An unknown suite, a non-positive amplitude, a negative seed, an
        ``[[effects]]`` table of the rig that the effects refuse, or, for a rig
        with a dynamic model, an experiment at another sample rate than the rig's.
    """
    rig = SimulatedRig(config)
    seed = config.seed if seed is None else int(seed)
    specs = get_suite(suite, config.inputs, amplitude_v=amplitude_v, sample_rate_hz=config.sample_rate_hz)
    if config.model is not None:
        for spec in specs:
            if spec.sample_rate_hz not in (None, config.sample_rate_hz):
                raise InputError(f"rig {config.name}: experiment {spec.name} of suite {suite} runs at "
                                 f"{spec.sample_rate_hz:g} Hz, but the rig's dynamic model at "
                                 f"{config.sample_rate_hz:g} Hz only")
    experiments = []
    for done, spec in enumerate(specs):
        if progress is not None:
            progress(spec.name, done=done, total=len(specs))
        t, U = spec.command(len(config.inputs), config.sample_rate_hz)
        run = rig.run(t, U, rng=experiment_rng(seed, spec.name))
        info = spec.describe(config.inputs) | {"n_saturated": run.n_saturated}
        excited = tuple(config.inputs[d.input_index] for d in spec.drives)
        experiments.append(Experiment(spec.name, t, run.U, run.Y, excited=excited, kind=spec.kind, info=info,
                                      period_samples=spec.period_samples))
    return Recording(
        inputs=config.inputs,
        outputs=config.outputs,
        experiments=tuple(experiments),
        source="simulated",
        seed=seed,
        provenance={
            "stage": "characterize",
            "mbwpipe_version": __version__,
            "rig": config.name,
            "suite": suite,
            "suite_version": SUITE_VERSION,
            "amplitude_v": amplitude_v,
            "seed": seed,
            **({"rig_model": dict(config.model_source)} if config.model_source else {}),
        },
        rig_config=config.text,
    )
