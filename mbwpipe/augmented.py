"""Augmented models: the classical Bouc-Wen model plus diagnosed effects (creep, dynamics, asymmetry).

An augmented parameter file is a parameter file with an ``effects`` list of
the same tables a rig file takes (:mod:`mbwpipe.effects`); this module runs
such a model: Bouc-Wen core, then the effects in order.  Effects marked as
record-specific nuisance (drift) are not predictive and are skipped.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .effects import FACTORIES
from .errors import InputError
from .formats.rig import RigConfig
from .model import BoucWenParams, simulate

FloatArray = NDArray[np.float64]
PREDICTIVE = ("creep", "dynamics", "asymmetry")


def _config(params: BoucWenParams, sample_rate_hz: float) -> RigConfig:
    return RigConfig(name="augmented", description="", seed=0, sample_rate_hz=sample_rate_hz, params=params,
                     limit_v=np.full(params.n_inputs, np.inf), noise_rms_um=np.zeros(params.n_outputs),
                     quantum_um=0.0)


def build_effects(params: BoucWenParams, tables: Sequence[Mapping[str, Any]], *, sample_rate_hz: float) -> list[Any]:
    cfg = _config(params, sample_rate_hz)
    out = []
    for table in tables:
        kind = str(table.get("type"))
        if kind not in PREDICTIVE:
            continue
        clean = {k: v for k, v in table.items() if k not in ("fitted_gain", "note")}
        try:
            out.append(FACTORIES[kind](clean, cfg))
        except KeyError:
            raise InputError(f"unknown effect {kind!r} in the augmented model") from None
    return out


def simulate_augmented(params: BoucWenParams, effects: Sequence[Mapping[str, Any]], t: ArrayLike,
                       U: ArrayLike) -> FloatArray:
    """Output (N, n) µm of the augmented model for inputs ``U`` (N, k) V at times ``t`` (N,) s."""
    t_arr = np.asarray(t, dtype=np.float64)
    U_arr = np.ascontiguousarray(U, dtype=np.float64)
    rate = (t_arr.size - 1) / max(float(t_arr[-1] - t_arr[0]), 1e-12)
    rng = np.random.default_rng(0)
    U_core = U_arr
    fx = build_effects(params, effects, sample_rate_hz=rate)
    for e in fx:
        hook = getattr(e, "apply_input", None)
        if hook is not None:
            U_core = hook(t_arr, U_core, rng)
    Y = simulate(params, U_core)
    for e in fx:
        Y = e.apply(t_arr, U_core, Y, rng)
    return Y
