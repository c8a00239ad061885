"""Where: the classical model's residual by segment class, rate and frequency band, against the noise floor."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..formats.recording import Recording
from ..paths import turning_points
from .records import STILL_RTOL, TURN_FRACTION, FloatArray, Record

POST_REVERSAL_S = 0.03  # the segment after a turning point, s
VOLTAGE_BAND = 0.05  # |u| below this fraction of the range: "rest"; above: positive or negative voltage
BANDS_HZ = ((0.0, 1.0), (1.0, 10.0), (10.0, 100.0), (100.0, 1000.0), (1000.0, np.inf))
RATE_BINS_V_PER_S = (0.0, 1.0, 100.0, 1000.0, 10000.0, np.inf)


def segment_masks(r: Record, j: int | None) -> dict[str, NDArray[np.bool_]]:
    """The segment classes of a record as sample masks (rising, falling, post-reversal, hold, rest, ...).

    Parameters
    ----------
    r : Record
        The record.
    j : int or None
        Its one moving input; None when several or none move (one class, "at rest").

    Returns
    -------
    dict of str to ndarray of bool, shape (N,)
    """
    N = r.t.size
    masks: dict[str, NDArray[np.bool_]] = {}
    if j is None:
        masks["at rest"] = np.ones(N, dtype=bool)
        return masks
    u = r.U[:, j]
    du = np.concatenate([[0.0], np.diff(u)])
    span = float(np.ptp(u))
    masks["rising"] = du > STILL_RTOL * max(span, 1.0)
    masks["falling"] = du < -STILL_RTOL * max(span, 1.0)
    post = np.zeros(N, dtype=bool)
    for q in turning_points(u, threshold=TURN_FRACTION * span):
        post |= (r.t >= r.t[q]) & (r.t < r.t[q] + POST_REVERSAL_S)
    masks["post-reversal"] = post
    if r.hold:
        still = np.abs(du) <= STILL_RTOL * max(span, 1.0)
        masks["hold"] = still & (np.abs(u) > VOLTAGE_BAND * span)
        masks["rest"] = still & (np.abs(u) <= VOLTAGE_BAND * span)
    masks["positive voltage"] = u > VOLTAGE_BAND * span
    masks["negative voltage"] = u < -VOLTAGE_BAND * span
    if r.fast:
        masks["fast record"] = np.ones(N, dtype=bool)
    return masks


def _band_rms(res: FloatArray, dt: float) -> list[float]:
    N = res.size
    if N < 8:
        return [0.0] * len(BANDS_HZ)
    spec = np.fft.rfft(res - res.mean())
    f = np.fft.rfftfreq(N, dt)
    power = np.abs(spec) ** 2 / N**2 * 2
    return [float(np.sqrt(power[(f >= lo) & (f < hi)].sum())) for lo, hi in BANDS_HZ]


def localise(records: Sequence[Record], rec: Recording, sigma: FloatArray) -> dict[str, Any]:
    """The ``where`` section of a diagnosis: residual RMS by transfer and segment class, band and rate.

    Parameters
    ----------
    records : sequence of Record
        The records.
    rec : Recording
        Their recording (names).
    sigma : ndarray, shape (n,)
        Noise floor per output, µm.

    Returns
    -------
    dict
        ``segments``, ``frequency_bands_hz``, ``band_rms_um``, ``rate_bins_v_per_s``, ``rate_rms_um``,
        ``noise_floor_um``.
    """
    table: dict[str, Any] = {}
    bands: dict[str, Any] = {}
    rates: dict[str, Any] = {}
    for r in records:
        res = (r.Y - r.Ymodel)
        res = res - res[r.keep].mean(axis=0)
        js: list[int | None] = list(r.excited) if len(r.excited) == 1 else [None]
        label_in = rec.inputs[r.excited[0]] if len(r.excited) == 1 else ("all" if r.excited else "none")
        masks = segment_masks(r, js[0])
        dt = float(np.median(np.diff(r.t)))
        for i, oname in enumerate(rec.outputs):
            key = f"{oname}<-{label_in}"
            cell = table.setdefault(key, {})
            for cls, m in masks.items():
                m = m & r.keep
                if m.sum() < 3:
                    continue
                acc = cell.setdefault(cls, [0.0, 0])
                acc[0] += float(np.sum(res[m, i] ** 2))
                acc[1] += int(m.sum())
            b = bands.setdefault(key, np.zeros(len(BANDS_HZ)))
            bands[key] = np.sqrt(b**2 + np.square(_band_rms(res[r.keep, i], dt)))
            if js[0] is not None:
                rate = np.abs(np.gradient(r.U[:, js[0]], r.t))
                edges = RATE_BINS_V_PER_S
                rc = rates.setdefault(key, [[0.0, 0] for _ in range(len(edges) - 1)])
                for q in range(len(edges) - 1):
                    m = r.keep & (rate >= edges[q]) & (rate < edges[q + 1])
                    rc[q][0] += float(np.sum(res[m, i] ** 2))
                    rc[q][1] += int(m.sum())
    out: dict[str, Any] = {}
    for key, cell in table.items():
        i = rec.outputs.index(key.split("<-")[0])
        out[key] = {cls: {"rms_um": float(np.sqrt(s / c)), "rms_over_noise": float(np.sqrt(s / c) / sigma[i]),
                          "samples": c} for cls, (s, c) in cell.items()}
    return {
        "segments": out,
        "frequency_bands_hz": [[lo, None if np.isinf(hi) else hi] for lo, hi in BANDS_HZ],
        "band_rms_um": {k: [float(x) for x in v] for k, v in bands.items()},
        "rate_bins_v_per_s": [None if np.isinf(x) else x for x in RATE_BINS_V_PER_S],
        "rate_rms_um": {k: [float(np.sqrt(s / c)) if c else None for s, c in v] for k, v in rates.items()},
        "noise_floor_um": {o: float(s) for o, s in zip(rec.outputs, sigma)},
    }
