"""Identification of Bouc-Wen hysteresis joined to MIMO linear dynamics from periodic multisines.

The frequency-domain practice of system identification (Pintelon and Schoukens, System Identification, a
frequency domain approach, 2nd ed., 2012), then the hysteresis in the time domain:

1. per excitation level (experiments grouped by their inputs' RMS), the nonparametric frequency-response
   matrix with its noise and total variances (:func:`mbwpipe._frequency.estimate_frf`);
2. a linear state space of the chosen order fitted to an FRM (frequency-domain subspace, then weighted
   nonlinear least squares: :func:`mbwpipe._frequency.fit_state_space`);
3. the hysteresis joined to it in one of two structures (:mod:`mbwpipe.dynamics`), its parameters fitted by
   nonlinear least squares on the periodic steady state of every level at once (one period per
   experiment, the measured output averaged over the periods);
4. the linear part fitted again to the effective input the hysteresis gives (the "best linear
   approximation" of the linear part once the hysteresis is known), and step 3 again.

The parametrisation (``theta``), the same for both structures: ``K`` (n_w x n_z, full), and per channel
``log beta`` and ``gamma / beta`` (bounded: |gamma| < beta keeps the loops bounded);
the hysteresis is Eq. 4 with ``A_h = K``, ``B_h = diag(beta)``, ``Gamma_h = diag(gamma)``:

- **cascade**: ``z = u`` (V); ``D_h = I + K``: ``w = u + K u - h(u)`` is ``u`` itself for small motions and
  grows where the loops open; the dynamics are driven by ``w`` alone (``B_w``, ``D_w`` from the linear fit,
  ``B_u = D_u = 0``): ``y = G(q) w``, the form ``compensate`` inverts.
- **feedback**: ``z = C x + D u``, the linear part's output (µm, without the hysteresis' direct term, so
  that there is no algebraic loop); ``D_h = K``: ``w = K z - h(z)`` is zero for small motions and acts as an
  extra input voltage (``B_w = B_u``, ``D_w = D_u``): ``y = G(q) (u + w)``.  The loop softens as the amplitude
  grows: the resonances move down and the low-frequency gain rises.

Arrays: a periodic record has ``U`` of shape (P, N, k) in V and ``Y`` (P, N, n) in µm (period, sample,
channel).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._frequency import FrequencyResponse, StateSpaceFit, estimate_frf, fit_state_space
from ._lsq import levenberg_marquardt
from .dynamics import DynamicModel, estimate_state, periodic_state, simulate_dynamic
from .errors import IdentificationError, InputError
from .model import BoucWenParams

FloatArray = NDArray[np.float64]
Progress = Callable[[str], None]

#: Levels whose inputs' RMS differ by less than this factor are one level.
LEVEL_RATIO = 1.15
#: Bounds of the hysteresis parameters: |K| entries, log beta (per unit of z), gamma / beta.
K_BOUND = 3.0
LOG_BETA_BOUNDS = (-8.0, 4.0)
GAMMA_RATIO_BOUND = 0.99
#: Samples of each period given to the state estimate in the protocol's figure.
PROTOCOL_SAMPLES = 100


@dataclass(frozen=True)
class Periodic:
    """One experiment of periodic input: P periods of N samples.

    Parameters
    ----------
    name : str
        The experiment's name.
    U : ndarray, shape (P, N, k)
        Inputs, V.
    Y : ndarray, shape (P, N, n)
        Outputs, µm.
    """

    name: str
    U: FloatArray
    Y: FloatArray

    @property
    def level(self) -> float:
        """The inputs' RMS, V (mean over the channels)."""
        return float(np.sqrt(np.mean(self.U ** 2)))

    @property
    def steady_input(self) -> FloatArray:
        """One period of the input (the last), V, shape (N, k)."""
        return np.ascontiguousarray(self.U[-1])

    @property
    def mean_output(self) -> FloatArray:
        """The output averaged over the periods (the noise divided by P), µm, shape (N, n)."""
        return self.Y.mean(axis=0)


def group_levels(records: Sequence[Periodic]) -> list[list[Periodic]]:
    """The records grouped by excitation level, lowest first (RMS within ``LEVEL_RATIO`` of the group's first).

    Parameters
    ----------
    records : sequence of Periodic

    Returns
    -------
    list of list of Periodic
        In each group the records keep their given order.
    """
    order = sorted(range(len(records)), key=lambda i: records[i].level)
    groups: list[list[int]] = []
    for i in order:
        if groups and records[i].level <= LEVEL_RATIO * records[groups[-1][0]].level:
            groups[-1].append(i)
        else:
            groups.append([i])
    return [[records[i] for i in sorted(g)] for g in groups]


def level_frf(records: Sequence[Periodic], fs_hz: float) -> FrequencyResponse:
    """The FRM of one level from its records (the first whole multiple of k realisations).

    Parameters
    ----------
    records : sequence of Periodic
        Records of one level: same N and P, at least k of them, at least 2 periods.
    fs_hz : float
        Sampling frequency, Hz.

    Returns
    -------
    FrequencyResponse

    Raises
    ------
    InputError
        Fewer records than inputs, records of different lengths, one period only, or realisations that do not
        excite the inputs independently.
    """
    k = records[0].U.shape[2]
    usable = len(records) - len(records) % k
    if usable < k:
        raise InputError(f"a level needs at least {k} realisations (one per input) for its frequency response, "
                         f"got {len(records)}")
    shapes = {(r.U.shape, r.Y.shape) for r in records[:usable]}
    if len(shapes) != 1:
        raise InputError("the realisations of a level must have the same periods and samples")
    U = np.stack([r.U for r in records[:usable]], axis=-1).transpose(1, 2, 3, 0)  # (N, k, R, P)
    Y = np.stack([r.Y for r in records[:usable]], axis=-1).transpose(1, 2, 3, 0)
    return estimate_frf(U, Y, fs_hz=fs_hz)


def smoothed(v: FloatArray, width: int = 31) -> FloatArray:
    """A variance (F, n, k) averaged over ``width`` neighbouring frequencies (one bin's estimate has a few degrees
    of freedom: its inverse as a weight would follow the noise of the estimate itself)."""
    pad = width // 2
    vp = np.pad(v, [(pad, pad), (0, 0), (0, 0)], mode="edge")
    c = np.cumsum(vp, axis=0)
    c = np.concatenate([np.zeros((1,) + v.shape[1:]), c])
    return (c[width:] - c[:-width]) / width


def fit_linear(frf: FrequencyResponse, order: int, *, max_nfev: int = 100) -> StateSpaceFit:
    """A linear state space of ``order`` fitted to an FRM, weights the smoothed noise variance.

    Parameters
    ----------
    frf : FrequencyResponse
    order : int
    max_nfev : int, optional
        Residual evaluations of the refinement.

    Returns
    -------
    StateSpaceFit
    """
    var = smoothed(frf.noise_var)
    var = np.maximum(var, 1e-12 * float(np.max(var)))
    return fit_state_space(frf.G, freq_hz=frf.freq_hz, variance=var, fs_hz=frf.fs_hz, order=order,
                           max_nfev=max_nfev)


def n_theta(n_w: int, n_z: int) -> int:
    """The number of hysteresis parameters: ``K`` (n_w x n_z), log beta and gamma / beta per channel."""
    return n_w * n_z + 2 * min(n_w, n_z)


def theta_bounds(n_w: int, n_z: int) -> tuple[FloatArray, FloatArray]:
    """Lower and upper bounds of ``theta``."""
    m = min(n_w, n_z)
    lo = np.concatenate([np.full(n_w * n_z, -K_BOUND), np.full(m, LOG_BETA_BOUNDS[0]), np.full(m, -GAMMA_RATIO_BOUND)])
    hi = np.concatenate([np.full(n_w * n_z, K_BOUND), np.full(m, LOG_BETA_BOUNDS[1]), np.full(m, GAMMA_RATIO_BOUND)])
    return lo, hi


def hysteresis_of(theta: FloatArray, structure: str, n_w: int, n_z: int) -> BoucWenParams:
    """The hysteresis of ``theta`` in a structure (module docstring)."""
    m = min(n_w, n_z)
    K = theta[: n_w * n_z].reshape(n_w, n_z)
    beta = np.exp(theta[n_w * n_z: n_w * n_z + m])
    gamma = theta[n_w * n_z + m:] * beta
    B = np.zeros((n_w, n_z))
    G = np.zeros((n_w, n_z))
    B[np.arange(m), np.arange(m)] = beta
    G[np.arange(m), np.arange(m)] = gamma
    D = K + np.eye(n_w, n_z) if structure == "cascade" else K
    return BoucWenParams(D=D, A=K, B=B, Gamma=G, inputs=tuple(f"z{j + 1}" for j in range(n_z)),
                         outputs=tuple(f"w{i + 1}" for i in range(n_w)))


def assemble(structure: str, lin: StateSpaceFit, theta: FloatArray, *, inputs: Sequence[str],
             outputs: Sequence[str]) -> DynamicModel:
    """The model of a structure from its linear part and hysteresis parameters (module docstring).

    Parameters
    ----------
    structure : {"cascade", "feedback"}
    lin : StateSpaceFit
        The linear part (A, B, C, D), µm/V.
    theta : ndarray
        The hysteresis parameters (:func:`n_theta` of them).
    inputs, outputs : sequence of str
        The device's names.

    Returns
    -------
    DynamicModel
    """
    n, k = lin.D.shape
    m = lin.A.shape[0]
    if structure == "cascade":
        hyst = hysteresis_of(theta, structure, k, k)
        return DynamicModel(hysteresis=hyst, A=lin.A, B_u=np.zeros((m, k)), B_w=lin.B, C=lin.C,
                            D_u=np.zeros((n, k)), D_w=lin.D, C_z=np.zeros((k, m)), D_zu=np.eye(k),
                            sample_time_s=lin.dt_s, inputs=tuple(inputs), outputs=tuple(outputs))
    if structure == "feedback":
        hyst = hysteresis_of(theta, structure, k, n)
        return DynamicModel(hysteresis=hyst, A=lin.A, B_u=lin.B, B_w=lin.B, C=lin.C, D_u=lin.D, D_w=lin.D,
                            C_z=lin.C, D_zu=lin.D, sample_time_s=lin.dt_s, inputs=tuple(inputs),
                            outputs=tuple(outputs))
    raise InputError(f"unknown structure {structure!r}: cascade or feedback")


def theta_start(structure: str, records: Sequence[Periodic], lin: StateSpaceFit) -> FloatArray:
    """A start: no hysteresis (``K = 0``), ``beta`` the inverse of a third of the largest level's RMS of z."""
    n, k = lin.D.shape
    top = max(records, key=lambda r: r.level)
    scale = (np.sqrt(np.mean(top.U ** 2, axis=(0, 1))) if structure == "cascade"
             else np.sqrt(np.mean(top.Y ** 2, axis=(0, 1))))
    n_w, n_z = (k, k) if structure == "cascade" else (k, n)
    m = min(n_w, n_z)
    lo, hi = theta_bounds(n_w, n_z)
    theta = np.concatenate([np.zeros(n_w * n_z), np.log(3.0 / np.maximum(scale[:m], 1e-12)), np.zeros(m)])
    return np.clip(theta, lo, hi)


def steady_output(model: DynamicModel, record: Periodic) -> FloatArray:
    """The model's periodic steady state over one period of the record's input, µm (N, n)."""
    U = record.steady_input
    return simulate_dynamic(model, U, state=periodic_state(model, U, max_periods=4, rtol=1e-6))


def protocol_error(model: DynamicModel, records: Sequence[Periodic], *, n0: int = PROTOCOL_SAMPLES) -> float:
    """The benchmark's figure on records: each period predicted from the periodic state refined on its first
    ``n0`` measured samples, the RMS error from sample ``n0`` on, per output, averaged over periods, records
    and outputs, µm.

    Parameters
    ----------
    model : DynamicModel
    records : sequence of Periodic
    n0 : int, optional

    Returns
    -------
    float
    """
    errors = []
    for r in records:
        for p in range(r.U.shape[0]):
            U = np.ascontiguousarray(r.U[p])
            start = periodic_state(model, U, max_periods=4, rtol=1e-6)
            start = estimate_state(model, U, r.Y[p], n0, start=start)
            Yp = simulate_dynamic(model, U, state=start)
            errors.append(np.sqrt(np.mean((Yp[n0:] - r.Y[p][n0:]) ** 2, axis=0)))
    return float(np.mean(errors))


@dataclass(frozen=True)
class HysteresisFit:
    """The hysteresis parameters fitted to a linear part.

    Parameters
    ----------
    theta : ndarray
    rms_um : float
        RMS error of the periodic steady states over every record, µm.
    nfev : int
        Residual evaluations.
    stopped : str
        Why the fit ended (``converged``, ``budget``, ``evaluations``).
    """

    theta: FloatArray
    rms_um: float
    nfev: int
    stopped: str


def fit_hysteresis(structure: str, lin: StateSpaceFit, records: Sequence[Periodic], theta0: FloatArray, *,
                   inputs: Sequence[str], outputs: Sequence[str], max_seconds: float | None = None,
                   max_nfev: int = 30, progress: Progress | None = None) -> HysteresisFit:
    """Fit the hysteresis parameters on the periodic steady states of every record (Levenberg-Marquardt,
    finite-difference Jacobian), the linear part fixed.

    Each output of each record is weighted by the inverse of its standard deviation (the records of small
    levels count as much as the large ones).  A model that cannot be simulated (a loop made unstable, a step
    too large to integrate) gets a large residual.

    Parameters
    ----------
    structure : {"cascade", "feedback"}
    lin : StateSpaceFit
    records : sequence of Periodic
    theta0 : ndarray
        The start.
    inputs, outputs : sequence of str
    max_seconds : float, optional
        Wall-clock budget, s: the fit stops at its best point then.
    max_nfev : int, optional
        Residual evaluations of the steps (each Jacobian costs ``len(theta)`` more).
    progress : callable, optional
        Receives a line per Jacobian.

    Returns
    -------
    HysteresisFit
    """
    targets = [r.mean_output for r in records]
    weights = [1.0 / np.maximum(np.std(t, axis=0), 1e-12) / np.sqrt(t.size) for t in targets]
    lo, hi = theta_bounds(*_dims(structure, lin))
    size = sum(t.size for t in targets)

    def residual(theta: FloatArray) -> FloatArray:
        try:
            model = assemble(structure, lin, theta, inputs=inputs, outputs=outputs)
            r = np.concatenate([((steady_output(model, rec) - t) * w).ravel()
                                for rec, t, w in zip(records, targets, weights)])
        except InputError:
            return np.full(size, 1e3 / np.sqrt(size))
        return r if np.all(np.isfinite(r)) else np.full(size, 1e3 / np.sqrt(size))

    t0 = time.monotonic()
    count = [0]

    def jacobian(theta: FloatArray, r0: FloatArray) -> FloatArray:
        J = np.empty((r0.size, theta.size))
        for i in range(theta.size):
            step = 1e-4 * max(1.0, abs(theta[i]))
            th = theta.copy()
            th[i] = th[i] + step if th[i] + step <= hi[i] else th[i] - step
            J[:, i] = (residual(th) - r0) / (th[i] - theta[i])
        count[0] += 1
        if progress is not None:
            progress(f"{structure}: hysteresis step {count[0]}, weighted RMS {float(np.sqrt(r0 @ r0)):.4g}, "
                     f"{time.monotonic() - t0:.0f} s")
        return J

    sol = levenberg_marquardt(residual, jacobian, np.clip(theta0, lo, hi), lo, hi, max_nfev=max_nfev,
                              max_seconds=max_seconds, tol=1e-8)
    stopped = "converged" if sol.converged else ("budget" if "time" in sol.message else "evaluations")
    model = assemble(structure, lin, sol.x, inputs=inputs, outputs=outputs)
    rms = float(np.sqrt(np.mean(np.concatenate([(steady_output(model, rec) - t).ravel()
                                                for rec, t in zip(records, targets)]) ** 2)))
    return HysteresisFit(theta=sol.x, rms_um=rms, nfev=int(sol.nfev) + count[0] * sol.x.size, stopped=stopped)


def _dims(structure: str, lin: StateSpaceFit) -> tuple[int, int]:
    n, k = lin.D.shape
    return (k, k) if structure == "cascade" else (k, n)


def refit_linear(model: DynamicModel, structure: str, records: Sequence[Periodic], order: int, fs_hz: float, *,
                 max_nfev: int = 100) -> StateSpaceFit:
    """The linear part fitted again, to the FRM from the effective input that the hysteresis gives.

    cascade: ``y = G w``; feedback: ``y = G (u + w)``; ``w`` from the model's periodic steady state.  The FRM
    is the least-squares solution over every record and period, ``G = (sum Y V^H) (sum V V^H)^-1`` at each
    excited bin, its variance from the scatter of the per-level solutions.

    Parameters
    ----------
    model : DynamicModel
        The current model.
    structure : {"cascade", "feedback"}
    records : sequence of Periodic
    order : int
    fs_hz : float
    max_nfev : int, optional

    Returns
    -------
    StateSpaceFit
    """
    N = records[0].U.shape[1]
    bins_all = None
    Vs, Ys = [], []
    for r in records:
        U = r.steady_input
        W = np.empty((U.shape[0], model.hysteresis.n_outputs))
        simulate_dynamic(model, U, state=periodic_state(model, U, max_periods=4, rtol=1e-6), hysteresis_output=W)
        V = W if structure == "cascade" else U + W
        Vs.append(np.fft.rfft(V, axis=0))
        Ys.append(np.fft.rfft(r.mean_output, axis=0))
        power = np.abs(np.fft.rfft(U, axis=0)) ** 2
        on = np.all(power > 1e-4 * power.max(axis=0), axis=1)
        bins_all = on if bins_all is None else bins_all & on
    assert bins_all is not None
    bins_all[0] = False
    if N % 2 == 0:
        bins_all[-1] = False
    bins = np.flatnonzero(bins_all)
    Vf = np.stack([v[bins] for v in Vs])  # (R, F, k)
    Yf = np.stack([y[bins] for y in Ys])  # (R, F, n)
    G = _ls_frm(Yf, Vf)
    groups = group_levels(records)
    idx = {id(r): i for i, r in enumerate(records)}
    per = [_ls_frm(Yf[[idx[id(r)] for r in g]], Vf[[idx[id(r)] for r in g]]) for g in groups
           if len(g) >= Vf.shape[2]]
    if len(per) >= 2:
        var = np.var(np.stack(per), axis=0) / len(per)
    else:
        var = np.full(G.shape, float(np.mean(np.abs(G) ** 2)) * 1e-4)
    var = smoothed(np.maximum(var, 1e-12 * float(np.max(var))))
    freq = bins * fs_hz / N
    return fit_state_space(G, freq_hz=freq, variance=var, fs_hz=fs_hz, order=order, max_nfev=max_nfev)


def _ls_frm(Yf: NDArray[np.complex128], Vf: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """``G(f) = argmin sum_r |Y_r(f) - G V_r(f)|^2``: (F, n, k) from Y (R, F, n) and V (R, F, k)."""
    YV = np.einsum("rfi,rfj->fij", Yf, Vf.conj())
    VV = np.einsum("rfi,rfj->fij", Vf, Vf.conj())
    return np.swapaxes(np.linalg.solve(np.swapaxes(VV, -1, -2), np.swapaxes(YV, -1, -2)), -1, -2)


def require_periodic(records: Sequence[Periodic]) -> None:
    """Refuse records the dynamic identification cannot use (one line)."""
    if not records:
        raise IdentificationError("the dynamic structures are identified from periodic multisines: no experiment "
                                  "of the recording has a period (ingest --period, or a periodic input)")
    if any(r.U.shape[0] < 2 for r in records):
        raise IdentificationError("the dynamic structures need at least 2 periods per experiment (the noise "
                                  "variance comes from their differences)")
