"""The simulated piezo rig: amplifier -> hysteresis core -> effects -> sensor.

Each part is a separate stage acting on whole signals (time on axis 0):

1. amplifier: clamps the commanded voltages to ``±limit_v`` (counts the
   saturated samples);
2. core: the multivariable Bouc-Wen model (Eq. 4) on the applied voltages,
   starting from ``h = 0`` at the first sample of every experiment (the
   actuator rests at 0 V between experiments); for a rig with a dynamic model
   (``RigConfig.model``), that model instead, from rest (x = 0, h = 0), by
   :func:`mbwpipe.dynamics.simulate_dynamic`, at its sample time only;
3. effects: unmodelled physics (creep, dynamics, asymmetry, drift ...), each
   an :class:`mbwpipe.effects.Effect` configured by an ``[[effects]]`` table
   of the rig file and registered in :data:`mbwpipe.effects.EFFECTS`;
   applied in file order by :func:`mbwpipe.effects.apply_chain` (each
   effect's ``apply_input`` acts on the voltages before the core, e.g. the
   amplifier's bandwidth);
4. sensor: first-order bandwidth ``bandwidth_hz`` (0: none), white noise of
   ``noise_rms_um`` and quantisation to ``quantum_um``.

The recorded U is the command after clamping: what a lab logs.

Randomness comes only from the ``numpy.random.Generator`` passed to
:meth:`SimulatedRig.run`, so a seed fixes every sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._filters import first_order
from .dynamics import simulate_dynamic
from .effects import apply_chain, apply_inputs, apply_outputs, build_effects
from .errors import InputError
from .formats.rig import RigConfig

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RigRun:
    """What a rig did with one command: applied voltages, measured outputs.

    Parameters
    ----------
    U : ndarray, shape (N, k)
        Applied voltages, V (the command after the amplifier's clamp).
    Y : ndarray, shape (N, n)
        Outputs as the sensors read them, µm.
    n_saturated : int
        Samples where at least one input hit its limit.
    """

    U: FloatArray  # (N, k) V, after the amplifier
    Y: FloatArray  # (N, n) µm, as the sensors read it
    n_saturated: int  # samples where at least one input hit its limit


class SimulatedRig:
    """A rig built from a :class:`RigConfig`.

    Parameters
    ----------
    config : RigConfig
        The rig file's contents.

    Attributes
    ----------
    config : RigConfig
        As given.
    effects : tuple of Effect
        The enabled effects of its ``[[effects]]`` tables, in file order.

    Raises
    ------
    FormatError
        A key an ``[[effects]]`` table's effect does not know.
    InputError
        An ``[[effects]]`` table whose values the effects refuse.
    """

    def __init__(self, config: RigConfig) -> None:
        self.config = config
        self.effects = build_effects(config.effects, config)

    @property
    def inputs(self) -> tuple[str, ...]:
        """Names of the k inputs."""
        return self.config.inputs

    @property
    def outputs(self) -> tuple[str, ...]:
        """Names of the n outputs."""
        return self.config.outputs

    def run(self, t: ArrayLike, U: ArrayLike, *, rng: np.random.Generator) -> RigRun:
        """Drive the rig with commands ``U`` (N, k) V at times ``t`` (N,) s.

        Parameters
        ----------
        t : array_like, shape (N,)
            Sample times, s.
        U : array_like, shape (N, k)
            Commanded voltages, V.
        rng : numpy.random.Generator
            The only source of randomness (effects, sensor noise).

        Returns
        -------
        RigRun

        Raises
        ------
        InputError
            Commands of the wrong shape, or voltages the core cannot take; for a
            dynamic model, times not spaced by its sample time.
        """
        cfg = self.config
        t_arr = np.asarray(t, dtype=np.float64)
        U_cmd = np.asarray(U, dtype=np.float64)
        k = len(cfg.inputs)
        if U_cmd.ndim != 2 or U_cmd.shape[1] != k or U_cmd.shape[0] != t_arr.shape[0]:
            raise InputError(f"rig {cfg.name}: commands must be (N, {k}) with N times")
        U_app = np.clip(U_cmd, -cfg.limit_v, cfg.limit_v)
        n_sat = int(np.count_nonzero(np.any(np.abs(U_cmd) > cfg.limit_v, axis=1)))
        if cfg.model is None:
            _U_core, Y = apply_chain(self.effects, cfg.params, t_arr, U_app, rng)
        else:
            check_sample_time(cfg, t_arr)
            U_core = apply_inputs(self.effects, t_arr, U_app, rng)
            Y = apply_outputs(self.effects, t_arr, U_core, simulate_dynamic(cfg.model, U_core), rng)
        if cfg.sensor_bandwidth_hz > 0:
            tau = 1.0 / (2 * np.pi * cfg.sensor_bandwidth_hz)
            Y = np.column_stack([first_order(np.ascontiguousarray(Y[:, i]), t_arr, tau) for i in range(Y.shape[1])])
        if np.any(cfg.noise_rms_um > 0):
            Y = Y + rng.standard_normal(Y.shape) * cfg.noise_rms_um
        if cfg.quantum_um > 0:
            Y = np.round(Y / cfg.quantum_um) * cfg.quantum_um
        return RigRun(U=U_app, Y=Y, n_saturated=n_sat)


def check_sample_time(config: RigConfig, t: FloatArray) -> None:
    """Times a rig's dynamic model can run at: spaced by its sample time (a static core runs at any rate).

    Parameters
    ----------
    config : RigConfig
        The rig.
    t : ndarray, shape (N,)
        Sample times, s.

    Returns
    -------
    None

    Raises
    ------
    InputError
        A dynamic model and times not spaced by its sample time.
    """
    if config.model is None or t.size < 2:
        return
    ts = config.model.sample_time_s
    dt = np.diff(t)
    if not np.all(np.abs(dt - ts) <= 1e-6 * ts):
        raise InputError(f"rig {config.name}: commands at {1.0 / float(np.median(dt)):g} Hz, but its dynamic model "
                         f"runs at {1.0 / ts:g} Hz only (sample time {ts:g} s)")
