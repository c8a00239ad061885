"""The linear part of the fine steering mirror fitted by mbwpipe and by libraries of the field (not a test; not run
by ``make bench``; TRAINING data only).

    PYTHONPATH=. python benchmarks/fsm_libraries.py [METHOD ...]

    METHOD: ours, subspace, n4sid, balred, fss, fss-weighted, fss-lm (default: all but fss-lm, about 4 minutes
    on 2 cores); the libraries it needs are not
    mbwpipe's dependencies: ``pip install nfoursid control slycot freq-statespace`` in a venv of its own.

The data: ``$FSM_DATA``, or ``../shared/data/fsm-benchmark`` beside the repository (the benchmark's ``.npy`` files,
CC BY 4.0: M. Floren et al., "Data-driven state-space identification and nonlinearity assessment of the CubeSpec
Fine Steering Mirror", ISMA-USD 2024; nonlinearbenchmark.org).  Only ``u_100mV_train.npy`` and
``y_100mV_train.npy`` are read; the test files are not.

One amplitude (100 mV), order 28.  Each method fits a linear state space on the training realisations 0-2 (both
periods) and is scored on the training realisations 3-5 by the benchmark's figure
(:func:`mbwpipe._dynfit.protocol_error`: each period predicted from the periodic state refined on its first 100
samples, the RMS error from sample 100 on, µm), the fit timed (wall clock):

- ``ours``: :func:`mbwpipe._dynfit.level_frf` and :func:`mbwpipe._dynfit.fit_linear` (frequency-domain subspace of
  McKelvey, Akçay and Ljung 1996, then Levenberg-Marquardt on the FRM weighted by the smoothed noise variance);
- ``subspace``: the same without the refinement (``fit_state_space(refine=False)``), and with unit weights (the
  same A and C; B and D by unweighted least squares, as freq-statespace's subspace step has them);
- ``n4sid``: nfoursid (time-domain subspace, PO-MOESP/N4SID after Verhaegen and Verdult) on one record: the three
  realisations, each its two periods, concatenated (the two junctions between realisations are transients the
  method takes as data); ``num_block_rows`` 10 and 20 (at least order / outputs).  Its SVD is patched to the thin
  one (the same subspace): as shipped (nfoursid 1.0.2) it forms the full T x T right factor, 19 GB for these
  49,152 samples, and is killed for want of memory;
- ``balred``: python-control's balanced truncation (``control.balred``, slycot's ab09ad) of our order-36 fit to 28
  (the time is that of the reduction alone, the order-36 fit's apart);
- ``fss``: freq-statespace's frequency-domain subspace (``lin.subspace_id``) on its own nonparametric BLA of the
  same records and excited bins: with one group of three realisations it has no total variance, so its fit is
  unweighted;
- ``fss-weighted``: the same with our weights injected (the smoothed noise variance in its normalised units in
  place of its total variance);
- ``fss-lm``: ``fss-weighted`` then its ``lin.optimize`` (optimistix' Levenberg-Marquardt, at most 100
  iterations).  On every excited bin it asks jax for 25.6 GB (the Jacobian) and fails; it is run on every
  ``FSS_STRIDE``-th bin, where on a 2-core machine shared with another job it had not finished in 8 minutes.

Every model is scored in mbwpipe's form (A, B, C, D in µm and V, through :func:`mbwpipe._dynfit.linear_model`);
its relative FRM error on the fitted FRM is printed beside it.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

from mbwpipe import _dynfit as dyn
from mbwpipe._frequency import FrequencyResponse, StateSpaceFit, fit_state_space

DATA = Path(os.environ.get("FSM_DATA", Path(__file__).resolve().parents[2] / "shared" / "data" / "fsm-benchmark"))
FS = 6400.0
ORDER = 28
INPUTS = ("u1", "u2", "u3")
OUTPUTS = ("y1", "y2", "y3")
#: freq-statespace's Levenberg-Marquardt on every excited bin asks for 25.6 GB (its Jacobian): on every 4th one.
FSS_STRIDE = 4
METHODS = ("ours", "subspace", "n4sid", "balred", "fss", "fss-weighted", "fss-lm")


def records(u: np.ndarray, y: np.ndarray, which: range) -> list[dyn.Periodic]:
    """Realisations as periodic records: U (P, N, k) in V, Y (P, N, n) in µm."""
    return [dyn.Periodic(f"r{r}", np.ascontiguousarray(u[:, :, r, :].transpose(2, 0, 1)),
                         np.ascontiguousarray(y[:, :, r, :].transpose(2, 0, 1))) for r in which]


def as_fit(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> StateSpaceFit:
    """(A, B, C, D) in µm and V as mbwpipe's StateSpaceFit (the fit's own diagnostics unknown: NaN)."""
    A, B, C, D = (np.asarray(M, dtype=np.float64) for M in (A, B, C, D))
    radius = float(np.max(np.abs(np.linalg.eigvals(A))))
    return StateSpaceFit(A, B, C, D, 1.0 / FS, weighted_cost=np.nan, frf_error=np.nan, subspace_weighted_cost=np.nan,
                         spectral_radius=radius, stable=radius < 1, subspace_stable=radius < 1, n_iterations=0)


def score(name: str, lin: StateSpaceFit, seconds: float, frf: FrequencyResponse, val: list[dyn.Periodic]) -> None:
    """One line: the fit's time, its FRM error, the validation figure (when the model is stable)."""
    err = float(np.sqrt(np.sum(np.abs(lin.frf(frf.freq_hz) - frf.G) ** 2) / np.sum(np.abs(frf.G) ** 2)))
    radius = float(np.max(np.abs(lin.poles)))
    figure = "n/a (unstable)"
    if radius < 1:
        try:
            figure = f"{dyn.protocol_error(dyn.linear_model(lin, inputs=INPUTS, outputs=OUTPUTS), val):.4f} µm"
        except Exception as exc:  # noqa: BLE001 - a model the protocol cannot run is reported, not fatal
            figure = f"n/a ({type(exc).__name__}: {exc})"
    print(f"  {name:34s} order {lin.order:2d}  fit {seconds:7.2f} s  FRM error {err:.4f}  "
          f"pole radius {radius:.5f}  validation {figure}")
    sys.stdout.flush()


def n4sid(fit: list[dyn.Periodic], block_rows: int) -> tuple[StateSpaceFit, float]:
    """nfoursid on the fit records concatenated (periods, then realisations)."""
    import pandas as pd
    from nfoursid.nfoursid import NFourSID
    from nfoursid.utils import Decomposition, Utils

    def thin(matrix: np.ndarray) -> Decomposition:
        """nfoursid's SVD without the full right factor (T x T: 19 GB for the 49,152 samples here)."""
        left, s, right = np.linalg.svd(matrix, full_matrices=False)
        return Decomposition(left, np.diag(s), right)

    Utils.eigenvalue_decomposition = staticmethod(thin)
    u = np.concatenate([r.U.reshape(-1, r.U.shape[2]) for r in fit])
    y = np.concatenate([r.Y.reshape(-1, r.Y.shape[2]) for r in fit])
    frame = pd.DataFrame(np.hstack([u, y]), columns=list(INPUTS + OUTPUTS))
    t0 = time.perf_counter()
    sid = NFourSID(frame, output_columns=list(OUTPUTS), input_columns=list(INPUTS), num_block_rows=block_rows)
    sid.subspace_identification()
    ss, _ = sid.system_identification(rank=ORDER)
    seconds = time.perf_counter() - t0
    return as_fit(ss.a, ss.b, ss.c, ss.d), seconds


def balred(lin36: StateSpaceFit) -> tuple[StateSpaceFit, float]:
    """python-control's balanced truncation of an order-36 fit to ORDER."""
    import control

    t0 = time.perf_counter()
    red = control.balred(control.ss(lin36.A, lin36.B, lin36.C, lin36.D, lin36.dt_s), ORDER, method="truncate")
    seconds = time.perf_counter() - t0
    return as_fit(red.A, red.B, red.C, red.D), seconds


def fss(u: np.ndarray, y: np.ndarray, frf: FrequencyResponse, *, weighted: bool, refine: bool,
        stride: int = 1) -> tuple[StateSpaceFit, float]:
    """freq-statespace's BLA fit (subspace, then with ``refine`` Levenberg-Marquardt) on realisations 0-2, on every
    ``stride``-th excited bin, in µm and V."""
    import freq_statespace as fss_

    t0 = time.perf_counter()
    data = fss_.create_data_object(u[:, :, :3, :], y[:, :, :3, :], f_idx=frf.bins[::stride], fs=FS)
    norm = data.norm
    if weighted:
        var = np.maximum(dyn.smoothed(frf.noise_var), dyn.VARIANCE_FLOOR * float(np.mean(np.abs(frf.G) ** 2)))
        scale = (np.asarray(norm.u_std)[None, :] / np.asarray(norm.y_std)[:, None]) ** 2
        bla = dataclasses.replace(data.freq.G_bla, var_tot=var[::stride] * scale[None])
        data = dataclasses.replace(data, freq=dataclasses.replace(data.freq, G_bla=bla))
    model = fss_.lin.subspace_id(data, nx=ORDER, freq_weighting=weighted, logging_enabled=False)
    if refine:
        model = fss_.lin.optimize(model, data, freq_weighting=weighted, max_iter=100, print_every=-1)
    seconds = time.perf_counter() - t0
    su, sy = np.asarray(norm.u_std), np.asarray(norm.y_std)
    A, B, C, D = (np.asarray(M) for M in (model.A, model.B_u, model.C_y, model.D_yu))
    return as_fit(A, B / su[None, :], sy[:, None] * C, sy[:, None] * D / su[None, :]), seconds


def main(methods: list[str]) -> None:
    u = np.load(DATA / "u_100mV_train.npy")
    y = np.load(DATA / "y_100mV_train.npy") * 1e6  # µm
    fit, val = records(u, y, range(3)), records(u, y, range(3, 6))
    frf = dyn.level_frf(fit, FS)
    print(f"== 100 mV, order {ORDER}: fit on training realisations 0-2 ({frf.G.shape[0]} excited bins), "
          f"validation on 3-5 (the benchmark's figure, µm)")
    warm = dyn.fit_linear(frf, 8, max_nfev=5)  # compiles the simulation kernels outside the timings
    dyn.protocol_error(dyn.linear_model(warm, inputs=INPUTS, outputs=OUTPUTS), val[:1])
    if "ours" in methods:
        t0 = time.perf_counter()
        lin = dyn.fit_linear(frf, ORDER)
        score("ours (subspace + weighted LM)", lin, time.perf_counter() - t0, frf, val)
    if "subspace" in methods:
        var = np.maximum(dyn.smoothed(frf.noise_var), dyn.VARIANCE_FLOOR * float(np.mean(np.abs(frf.G) ** 2)))
        t0 = time.perf_counter()
        lin = fit_state_space(frf.G, freq_hz=frf.freq_hz, variance=var, fs_hz=FS, order=ORDER, refine=False)
        score("ours, subspace only", lin, time.perf_counter() - t0, frf, val)
        t0 = time.perf_counter()
        lin = fit_state_space(frf.G, freq_hz=frf.freq_hz, variance=np.ones(frf.G.shape), fs_hz=FS, order=ORDER,
                              refine=False)
        score("ours, subspace only, unit weights", lin, time.perf_counter() - t0, frf, val)
    if "n4sid" in methods:
        for rows in (10, 20):
            lin, seconds = n4sid(fit, rows)
            score(f"nfoursid N4SID (block rows {rows})", lin, seconds, frf, val)
    if "balred" in methods:
        t0 = time.perf_counter()
        lin36 = dyn.fit_linear(frf, 36)
        seconds36 = time.perf_counter() - t0
        score("ours, order 36", lin36, seconds36, frf, val)
        lin, seconds = balred(lin36)
        score("control.balred of ours 36 -> 28", lin, seconds, frf, val)
    for weighted, name in ((False, "fss"), (True, "fss-weighted")):
        if name in methods:
            lin, seconds = fss(u, y, frf, weighted=weighted, refine=False)
            score(f"freq-statespace subspace ({'our weights' if weighted else 'unweighted'})", lin, seconds, frf, val)
    if "fss-lm" in methods:
        lin, seconds = fss(u, y, frf, weighted=True, refine=True, stride=FSS_STRIDE)
        score(f"freq-statespace + LM (our weights, 1/{FSS_STRIDE} bins)", lin, seconds, frf, val)

if __name__ == "__main__":
    chosen = sys.argv[1:] or [m for m in METHODS if m != "fss-lm"]
    unknown = set(chosen) - set(METHODS)
    if unknown:
        sys.exit(f"unknown method(s) {sorted(unknown)}: choose from {', '.join(METHODS)}")
    main(chosen)
