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
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._frequency import FrequencyResponse, StateSpaceFit, estimate_frf, fit_state_space
from ._lsq import levenberg_marquardt
from . import _threads
from .dynamics import DynamicModel, periodic_state, predict_outputs, simulate_dynamic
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
#: The largest opening of the loop (beta times the step of z) in one sample that the bounds allow.
BETA_STEP = 3.0
#: The start of K (the share of the hysteresis: 0 is silent): of the cascade's K, and of the feedback's K times the
#: linear part's static gain.
K_START = 0.2
K_START_FEEDBACK = 0.02
#: Samples of each period given to the state estimate in the protocol's figure.
PROTOCOL_SAMPLES = 100
#: The orders tried when none is given (chosen on the validation records), and the one taken when the records
#: allow no validation.
ORDERS = (12, 20, 28, 36)
DEFAULT_ORDER = 28
#: A larger order is kept only when it predicts the validation records better by more than this share.
ORDER_MARGIN = 0.02
#: Rounds of (linear part fitted again, hysteresis fitted again) at most, while each gains REFIT_GAIN or more.
REFIT_ROUNDS = 4
REFIT_GAIN = 0.01
STRUCTURES = ("cascade", "feedback")
#: Bins whose effective input power (summed over the records) is below this share of the median bin's are left
#: out of the linear part's fit again.
HARMONIC_POWER = 1e-6
#: The smallest variance of an FRM element taken as its weight's inverse, relative to the mean |G|^2 (noise-free
#: simulated records have none).
VARIANCE_FLOOR = 1e-10


@dataclass(frozen=True, eq=False)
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


#: A leading period whose output differs from the last one's by more than this many times the difference of the
#: last two is a transient (a record from rest: the dynamics settling, the hysteresis leaving its virgin curve).
TRANSIENT_RATIO = 3.0


def steady_periods(record: Periodic) -> Periodic:
    """The record without its leading transient periods.

    With three periods or more, a leading period is dropped while its output differs from the last period's by
    more than :data:`TRANSIENT_RATIO` times the RMS difference of the last two (the noise); two periods are
    kept, at least.  Measured multisines are usually recorded in steady state: nothing is dropped then.

    Parameters
    ----------
    record : Periodic

    Returns
    -------
    Periodic
        The same record, or one with fewer periods.
    """
    Y = record.Y
    P = Y.shape[0]
    if P < 3:
        return record
    noise = float(np.sqrt(np.mean((Y[-1] - Y[-2]) ** 2)))
    first = 0
    while P - first > 2 and float(np.sqrt(np.mean((Y[first] - Y[-1]) ** 2))) > TRANSIENT_RATIO * max(noise, 1e-300):
        first += 1
    return record if first == 0 else Periodic(record.name, record.U[first:], record.Y[first:])


def sample_rate_hz(experiments: Sequence[Any], *, rtol: float = 1e-6) -> float:
    """The one sample rate of experiments, Hz: every interval of every one within ``rtol`` of the mean interval.

    Parameters
    ----------
    experiments : sequence of Experiment
        Each with its sample times ``t`` (s) and ``name``.
    rtol : float, optional
        The relative spread of the intervals taken as one rate.

    Returns
    -------
    float

    Raises
    ------
    InputError
        An experiment not uniformly sampled, or experiments at different rates: the dynamics need one sample time.
    """
    rates = []
    for e in experiments:
        dt = np.diff(e.t)
        if dt.size == 0 or not np.allclose(dt, dt.mean(), rtol=rtol, atol=0):
            raise InputError(f"experiment {e.name} is not uniformly sampled: the dynamics need one sample time")
        rates.append(1.0 / float(dt.mean()))
    if not rates or max(rates) > min(rates) * (1 + rtol):
        raise InputError(f"the periodic experiments have different sample rates ({min(rates, default=0):g} to "
                         f"{max(rates, default=0):g} Hz): the dynamics need one sample time")
    return float(np.mean(rates))


def periodic_experiments(experiments: Sequence[Any], names: Sequence[str] | None = None) -> list[Periodic]:
    """The experiments of periodic input with at least two periods, as :class:`Periodic`, their leading
    transient periods dropped (:func:`steady_periods`).

    Parameters
    ----------
    experiments : sequence
        Experiments with ``name``, ``t`` (N,) s, ``U`` (N, k) V, ``Y`` (N, n) µm and ``period_samples`` (0: not
        periodic), as a recording holds them.
    names : sequence of str, optional
        Only these experiments (default: every one).

    Returns
    -------
    list of Periodic
    """
    keep = set(names) if names else None
    out = []
    for e in experiments:
        P = e.period_samples
        if (keep is not None and e.name not in keep) or not P or len(e.t) // P < 2:
            continue
        reps = len(e.t) // P
        out.append(steady_periods(Periodic(e.name, np.ascontiguousarray(e.U[:reps * P].reshape(reps, P, -1)),
                                           np.ascontiguousarray(e.Y[:reps * P].reshape(reps, P, -1)))))
    return out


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
    of freedom: its inverse as a weight would follow the noise of the estimate itself).

    Parameters
    ----------
    v : ndarray, shape (F, n, k)
        The variance per frequency and element.
    width : int, optional
        Frequencies averaged (odd), the edges padded with their values.

    Returns
    -------
    ndarray, shape (F, n, k)
    """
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
    var = np.maximum(smoothed(frf.noise_var), VARIANCE_FLOOR * float(np.mean(np.abs(frf.G) ** 2)))
    return fit_state_space(frf.G, freq_hz=frf.freq_hz, variance=var, fs_hz=frf.fs_hz, order=order,
                           max_nfev=max_nfev)


def n_theta(n_w: int, n_z: int) -> int:
    """The number of hysteresis parameters: ``K`` (n_w x n_z), log beta and gamma / beta per channel.

    Parameters
    ----------
    n_w, n_z : int
        Hysteresis outputs and inputs.

    Returns
    -------
    int
    """
    return n_w * n_z + 2 * min(n_w, n_z)


def theta_bounds(n_w: int, n_z: int, beta_max: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Lower and upper bounds of ``theta``.

    Parameters
    ----------
    n_w, n_z : int
        Hysteresis outputs and inputs.
    beta_max : ndarray, optional
        Per channel, the largest beta (per unit of z).

    Returns
    -------
    ndarray, ndarray
        Lower and upper bounds.
    """
    m = min(n_w, n_z)
    top = np.full(m, LOG_BETA_BOUNDS[1]) if beta_max is None else np.minimum(LOG_BETA_BOUNDS[1], np.log(beta_max[:m]))
    lo = np.concatenate([np.full(n_w * n_z, -K_BOUND), np.full(m, LOG_BETA_BOUNDS[0]), np.full(m, -GAMMA_RATIO_BOUND)])
    hi = np.concatenate([np.full(n_w * n_z, K_BOUND), np.maximum(top, LOG_BETA_BOUNDS[0] + 1.0),
                         np.full(m, GAMMA_RATIO_BOUND)])
    return lo, hi


def hysteresis_of(theta: FloatArray, structure: str, n_w: int, n_z: int) -> BoucWenParams:
    """The hysteresis of ``theta`` in a structure (module docstring).

    Parameters
    ----------
    theta : ndarray
        :func:`n_theta` parameters.
    structure : {"cascade", "feedback"}
    n_w, n_z : int
        Hysteresis outputs and inputs.

    Returns
    -------
    BoucWenParams
        Named ``z1..`` (inputs) and ``w1..`` (outputs).
    """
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


def _z_of(structure: str, record: Periodic) -> FloatArray:
    """The hysteresis input's samples of a record (the measured output stands for the feedback structure's z)."""
    return record.steady_input if structure == "cascade" else record.mean_output


def theta_start(structure: str, records: Sequence[Periodic],
                lin: StateSpaceFit) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A start and the bounds of the hysteresis parameters.

    ``beta`` starts at the inverse of the largest level's RMS of z and is capped where one sample's step of z
    would open the loop by more than :data:`BETA_STEP` (the kernel would cut every sample into sub-steps: a
    hysteresis that saturates within one sample is not what multisine data determine).  ``K`` starts at
    :data:`K_START` (cascade) or :data:`K_START` times the inverse static gain of the linear part (feedback,
    V/µm, :data:`K_START_FEEDBACK`): at ``K = 0`` the hysteresis is silent and its shape has no gradient.

    Parameters
    ----------
    structure : {"cascade", "feedback"}
    records : sequence of Periodic
        The fit records.
    lin : StateSpaceFit
        The linear part.

    Returns
    -------
    ndarray, ndarray, ndarray
        The start, the lower and the upper bounds.
    """
    n, k = lin.D.shape
    n_w, n_z = _dims(structure, lin)
    m = min(n_w, n_z)
    top = max(records, key=lambda r: r.level)
    scale = np.sqrt(np.mean(_z_of(structure, top) ** 2, axis=0))
    step = np.max([np.quantile(np.abs(np.diff(_z_of(structure, r), axis=0)), 0.999, axis=0) for r in records], axis=0)
    lo, hi = theta_bounds(n_w, n_z, BETA_STEP / np.maximum(step, 1e-300))
    if structure == "cascade":
        K = K_START * np.eye(k)
    else:
        dc = lin.C @ np.linalg.solve(np.eye(lin.A.shape[0]) - lin.A, lin.B) + lin.D
        K = K_START_FEEDBACK * np.linalg.pinv(dc)
    theta = np.concatenate([K.ravel(), np.log(1.0 / np.maximum(scale[:m], 1e-300)), np.zeros(m)])
    return np.clip(theta, lo, hi), lo, hi


def steady_output(model: DynamicModel, record: Periodic) -> FloatArray:
    """The model's periodic steady state over one period of the record's input.

    Parameters
    ----------
    model : DynamicModel
    record : Periodic

    Returns
    -------
    ndarray, shape (N, n)
        Outputs, µm.
    """
    U = record.steady_input
    return simulate_dynamic(model, U, state=periodic_state(model, U, max_periods=4, rtol=1e-6))


def _map(func: Callable[..., Any], items: Sequence[Any]) -> list[Any]:
    """``func`` over ``items`` in order, on the cores (the simulation kernels release the GIL)."""
    n = _threads.workers(len(items))
    if n == 1:
        return [func(x) for x in items]
    with ThreadPoolExecutor(max_workers=n) as pool:
        return list(pool.map(func, items))


def protocol_error(model: DynamicModel, records: Sequence[Periodic], *, n0: int = PROTOCOL_SAMPLES) -> float:
    """The benchmark's figure on records: each period predicted from the periodic state refined on its first
    ``n0`` measured samples (:func:`mbwpipe.dynamics.predict_outputs`, as ``predict --periodic
    --initial-samples n0`` does), the RMS error from sample ``n0`` on, per output, averaged over periods,
    records and outputs, µm.

    Parameters
    ----------
    model : DynamicModel
    records : sequence of Periodic
    n0 : int, optional

    Returns
    -------
    float
    """
    def one(item: tuple[Periodic, int]) -> FloatArray:
        r, p = item
        Yp = predict_outputs(model, r.U[p], r.Y[p], initial_samples=n0, periodic=True)
        return np.sqrt(np.mean((Yp[n0:] - r.Y[p][n0:]) ** 2, axis=0))

    return float(np.mean(_map(one, [(r, p) for r in records for p in range(r.U.shape[0])])))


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
                   bounds: tuple[FloatArray, FloatArray], inputs: Sequence[str], outputs: Sequence[str],
                   max_seconds: float | None = None,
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
    bounds : (ndarray, ndarray)
        Lower and upper bounds (:func:`theta_start`).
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
    lo, hi = bounds
    size = sum(t.size for t in targets)

    def residual(theta: FloatArray) -> FloatArray:
        try:
            model = assemble(structure, lin, theta, inputs=inputs, outputs=outputs)
            outs = _map(lambda rec: steady_output(model, rec), records)
            r = np.concatenate([((y - t) * w).ravel() for y, t, w in zip(outs, targets, weights)])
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
    Vs, Ys = [], []
    for r in records:
        U = r.steady_input
        W = np.empty((U.shape[0], model.hysteresis.n_outputs))
        simulate_dynamic(model, U, state=periodic_state(model, U, max_periods=4, rtol=1e-6), hysteresis_output=W)
        V = W if structure == "cascade" else U + W
        Vs.append(np.fft.rfft(V, axis=0))
        Ys.append(np.fft.rfft(r.mean_output, axis=0))
    # every bin where the effective inputs, stacked over the records, are well conditioned: beyond the excited
    # band the hysteresis' harmonics excite the dynamics too, and the prediction needs them there
    VV_all = np.einsum("rfi,rfj->fij", np.stack(Vs), np.stack(Vs).conj())
    power = np.real(np.trace(VV_all, axis1=1, axis2=2))
    cond = np.linalg.cond(VV_all[1:])
    ok = np.zeros(power.size, dtype=bool)
    ok[1:] = (power[1:] > HARMONIC_POWER * np.median(power[1:])) & (cond < 1e8)
    if N % 2 == 0:
        ok[-1] = False
    bins = np.flatnonzero(ok)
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
    var = np.maximum(smoothed(var), VARIANCE_FLOOR * float(np.mean(np.abs(G) ** 2)))
    freq = bins * fs_hz / N
    return fit_state_space(G, freq_hz=freq, variance=var, fs_hz=fs_hz, order=order, max_nfev=max_nfev)


def _ls_frm(Yf: NDArray[np.complex128], Vf: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """``G(f) = argmin sum_r |Y_r(f) - G V_r(f)|^2``: (F, n, k) from Y (R, F, n) and V (R, F, k)."""
    YV = np.einsum("rfi,rfj->fij", Yf, Vf.conj())
    VV = np.einsum("rfi,rfj->fij", Vf, Vf.conj())
    return np.swapaxes(np.linalg.solve(np.swapaxes(VV, -1, -2), np.swapaxes(YV, -1, -2)), -1, -2)


def require_periodic(records: Sequence[Periodic]) -> None:
    """Refuse records the dynamic identification cannot use (one line).

    Parameters
    ----------
    records : sequence of Periodic

    Returns
    -------
    None

    Raises
    ------
    IdentificationError
        No record, or a record of one period.
    """
    if not records:
        raise IdentificationError("the dynamic structures are identified from periodic multisines: no experiment "
                                  "of the recording has a period (ingest --period, or a periodic input)")
    if any(r.U.shape[0] < 2 for r in records):
        raise IdentificationError("the dynamic structures need at least 2 periods per experiment (the noise "
                                  "variance comes from their differences)")


def split_validation(levels: Sequence[Sequence[Periodic]], k: int) -> tuple[list[Periodic], list[Periodic]]:
    """Fit and validation records: in each level, the first half of its groups of ``k`` realisations (rounded
    up) fit, the others validate; a level of one group fits only.

    Parameters
    ----------
    levels : sequence of sequence of Periodic
        :func:`group_levels`.
    k : int
        Inputs: the realisations of a group.

    Returns
    -------
    list of Periodic, list of Periodic
    """
    fit: list[Periodic] = []
    val: list[Periodic] = []
    for level in levels:
        groups = len(level) // k
        cut = k * ((groups + 1) // 2) if groups >= 2 else len(level)
        fit += list(level[:cut])
        val += list(level[cut:])
    return fit, val


def linear_model(lin: StateSpaceFit, *, inputs: Sequence[str], outputs: Sequence[str]) -> DynamicModel:
    """A linear state space as a :class:`DynamicModel` (a feedback structure whose hysteresis is silent).

    Parameters
    ----------
    lin : StateSpaceFit
    inputs, outputs : sequence of str

    Returns
    -------
    DynamicModel
    """
    n, k = lin.D.shape
    return assemble("feedback", lin, np.zeros(n_theta(k, n)), inputs=inputs,
                    outputs=outputs)


@dataclass(frozen=True)
class DynamicFit:
    """The dynamic identification's result.

    Parameters
    ----------
    model : DynamicModel
        The model kept.
    structure : str
        Its structure.
    order : int
        Its order.
    validation_um : dict
        Per structure tried, the validation records' figure per level (``protocol_error``), µm; empty when
        the records allow no validation.
    orders_um : dict
        Per order tried, the linear model's validation figure on the lowest level, µm.
    stages : list of dict
        What each step did (for the parameter file's provenance).
    stopped_short : str or None
        Why the identification stopped before its end (the budget), or None.
    """

    model: DynamicModel
    structure: str
    order: int
    validation_um: dict[str, dict[str, float]] = field(default_factory=dict)
    orders_um: dict[str, float] = field(default_factory=dict)
    stages: list[dict[str, Any]] = field(default_factory=list)
    stopped_short: str | None = None


def _remaining(deadline: float | None) -> float | None:
    return None if deadline is None else max(1.0, deadline - time.monotonic())


def _share(deadline: float | None, structures: Sequence[str], current: str) -> float | None:
    """The time a structure's hysteresis fit may take: the rest of the budget shared by the structures still to
    fit, with a fifth of it kept for the final fit on every record."""
    left = _remaining(deadline)
    if left is None:
        return None
    todo = len(structures) - list(structures).index(current)
    return max(1.0, 0.8 * left / todo / (1 + REFIT_ROUNDS / 2))


def identify_dynamic(records: Sequence[Periodic], *, inputs: Sequence[str], outputs: Sequence[str], fs_hz: float,
                     structures: Sequence[str] = STRUCTURES, order: int | None = None,
                     deadline: float | None = None, progress: Progress | None = None) -> DynamicFit:
    """Identify the dynamic structures from periodic multisines and keep the one that predicts best.

    1. The records grouped by level; per level the first half of its groups of realisations fit, the rest
       validate (:func:`split_validation`).
    2. The order (unless given): linear models of each of :data:`ORDERS` fitted to the lowest level's FRM,
       each scored on that level's validation records by the benchmark's figure (:func:`protocol_error`);
       the smallest order within :data:`ORDER_MARGIN` of the best is kept.
    3. Per structure: the linear part fitted to the lowest level's FRM (the nearest to the small-signal
       dynamics), the hysteresis fitted on the steady states of every level's fit records, the linear part
       fitted again to the effective input (:func:`refit_linear`), the hysteresis again; scored on the
       validation records of every level.
    4. The structure with the lowest mean validation figure is kept; its linear part and hysteresis fitted
       once more on every record (fit and validation) from where they are.

    Parameters
    ----------
    records : sequence of Periodic
        At least ``k`` realisations of at least 2 periods per level.
    inputs, outputs : sequence of str
    fs_hz : float
    structures : sequence of {"cascade", "feedback"}
        The structures to try.
    order : int, optional
        The linear order (default: chosen, step 2).
    deadline : float, optional
        ``time.monotonic()`` by which to finish: each fit stops at its best point then, and the steps not
        reached are skipped (``stopped_short`` says which).
    progress : callable, optional
        Receives a line per step and per iteration of the long ones.

    Returns
    -------
    DynamicFit

    Raises
    ------
    IdentificationError
        Records that are not periodic, have one period, or too few realisations per level.
    """
    say = progress or (lambda _line: None)
    require_periodic(records)
    k = records[0].U.shape[2]
    levels = group_levels(records)
    fit_recs, val_recs = split_validation(levels, k)
    low_fit = [r for r in levels[0] if r in fit_recs]
    stages: list[dict[str, Any]] = [{"stage": "levels", "rms_v": [round(g[0].level, 6) for g in levels],
                                     "records": [len(g) for g in levels], "fit": [r.name for r in fit_recs],
                                     "validation": [r.name for r in val_recs]}]
    t0 = time.monotonic()
    frf = level_frf(low_fit, fs_hz)
    stopped: str | None = None
    orders: dict[str, float] = {}
    low_val = [r for r in levels[0] if r in val_recs]
    if order is None:
        if not low_val:
            order = DEFAULT_ORDER
            stages.append({"stage": "order", "order": order, "rule": "default: no validation records"})
        else:
            for o in ORDERS:
                if deadline is not None and time.monotonic() > deadline:
                    stopped = f"the order was chosen among {sorted(int(x) for x in orders)} (time budget)"
                    break
                say(f"order {o}: linear fit to the {levels[0][0].level:.3g} V RMS level and its validation")
                lin = fit_linear(frf, o, max_nfev=40)
                orders[str(o)] = protocol_error(linear_model(lin, inputs=inputs, outputs=outputs), low_val)
            best = min(orders.values())
            order = min(int(o) for o, e in orders.items() if e <= (1 + ORDER_MARGIN) * best)
            stages.append({"stage": "order", "order": order, "validation_um": orders,
                           "rule": f"smallest order within {100 * ORDER_MARGIN:g} % of the best"})
    say(f"linear part of order {order} fitted to the lowest level")
    lin0 = fit_linear(frf, order)
    stages.append({"stage": "linear", "order": order, "frf_error": lin0.frf_error, "seconds": time.monotonic() - t0})
    # the hysteresis' few parameters are fitted on one record per level (the Jacobian costs a simulation of every
    # record per parameter), the linear part's many on every fit record
    shape_recs = [next(r for r in g if r in fit_recs) for g in levels]
    fits: dict[str, tuple[DynamicModel, dict[str, float]]] = {}
    for s in structures:
        if deadline is not None and time.monotonic() > deadline and fits:
            stopped = f"structures not tried (time budget): {', '.join(x for x in structures if x not in fits)}"
            break
        say(f"{s}: hysteresis fitted on every level's steady state")
        theta0, lo, hi = theta_start(s, fit_recs, lin0)
        lin, h = lin0, fit_hysteresis(s, lin0, shape_recs, theta0, bounds=(lo, hi), inputs=inputs, outputs=outputs,
                                      max_seconds=_share(deadline, structures, s), progress=say)
        cand = assemble(s, lin, h.theta, inputs=inputs, outputs=outputs)
        for rnd in range(REFIT_ROUNDS):
            if h.stopped == "budget" or (deadline is not None and time.monotonic() > deadline):
                break
            say(f"{s}: linear part fitted again to the effective input (round {rnd + 1})")
            lin1 = refit_linear(cand, s, fit_recs, order, fs_hz)
            h1 = fit_hysteresis(s, lin1, shape_recs, h.theta, bounds=(lo, hi), inputs=inputs, outputs=outputs,
                                max_seconds=_share(deadline, structures, s), progress=say)
            if not h1.rms_um < (1 - REFIT_GAIN) * h.rms_um:
                if h1.rms_um < h.rms_um:
                    lin, h = lin1, h1
                    cand = assemble(s, lin, h.theta, inputs=inputs, outputs=outputs)
                break
            lin, h = lin1, h1
            cand = assemble(s, lin, h.theta, inputs=inputs, outputs=outputs)
        h2 = h
        val = ({f"{g[0].level:.6g}": protocol_error(cand, [r for r in g if r in val_recs]) for g in levels
                if any(r in val_recs for r in g)} if val_recs else {})
        fits[s] = (cand, val)
        stages.append({"stage": s, "rms_um": h2.rms_um, "stopped": h2.stopped, "validation_um": val})
        if h2.stopped == "budget":
            stopped = f"the {s} fit stopped at its best point (time budget)"
    if val_recs:
        chosen = min(fits, key=lambda x: float(np.mean(list(fits[x][1].values()))))
    else:
        chosen = min(fits, key=lambda x: next(st["rms_um"] for st in stages if st["stage"] == x))
    model = fits[chosen][0]
    if val_recs and (deadline is None or time.monotonic() < deadline):
        say(f"{chosen}: fitted again on every record")
        lin = refit_linear(model, chosen, list(records), order, fs_hz)
        _, lo, hi = theta_start(chosen, list(records), lin)
        theta = np.clip(_theta_of(model, chosen), lo, hi)
        h = fit_hysteresis(chosen, lin, [next(iter(g)) for g in levels], theta, bounds=(lo, hi), inputs=inputs,
                           outputs=outputs, max_seconds=_remaining(deadline), progress=say)
        model = assemble(chosen, lin, h.theta, inputs=inputs, outputs=outputs)
        stages.append({"stage": "final", "structure": chosen, "rms_um": h.rms_um, "stopped": h.stopped})
        if h.stopped == "budget":
            stopped = "the final fit on every record stopped at its best point (time budget)"
    return DynamicFit(model=model, structure=chosen, order=order,
                      validation_um={s: v for s, (_, v) in fits.items()}, orders_um=orders, stages=stages,
                      stopped_short=stopped)


def _theta_of(model: DynamicModel, structure: str) -> FloatArray:
    """The parameters ``theta`` of a model that :func:`assemble` made."""
    hp = model.hysteresis
    m = min(hp.shape)
    idx = np.arange(m)
    beta = hp.B[idx, idx]
    return np.concatenate([hp.A.ravel(), np.log(beta), hp.Gamma[idx, idx] / beta])
