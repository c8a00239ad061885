"""identify: multivariable Bouc-Wen parameters from a recording (paper Sec. IV).

Procedure
---------
0. *Normalised coordinates.*  Each input is divided by its range in the
   recording (its largest peak-to-peak) and each output by its range; every
   fit, threshold, bound and start below works on these dimensionless
   signals, and the result is converted back exactly
   (:func:`mbwpipe.model.change_units`).  The same device measured in V or
   in units of 100 V, in µm or in nm, gives the same model.
1. *Direct transfers* (Eq. 10): for each input j < min(n, k), the SISO model
   ``y_j = D_jj U_j - h_j`` on the experiments that move U_j alone, at their
   largest amplitude (the external loop, Sec. VI-B-2).  With h(0) = 0 the
   state is proportional to A (Eq. 4 is homogeneous in (A, h)), so for given
   (B, Gamma) the output is *linear* in (D, A): a grid over the two shape
   parameters ``B + Gamma`` and ``B - Gamma`` (log-spaced, each linear
   problem solved exactly) maps the multimodal cost; its best distinct cells
   and the equation-error fit (the state equation is linear in A, B, Gamma
   once D is fixed) start bounded output-error least squares.
2. *Coupling transfers* (Eq. 13): with U_j alone, ``h_i`` (i != j) does not
   feed back on itself, so ``y_i = (D_ij - A_ij) U_j + B_ij phi_B + Gamma_ij
   phi_G`` with ``phi_B = int |dU_j| h_j`` and ``phi_G = int dU_j |h_j|``
   from the identified direct state: a *linear* least-squares problem.  Only
   ``D_ij - A_ij`` is determined; the split follows :data:`SPLIT_CONVENTION`.
3. *Joint refinement*: when experiments move several inputs at once (or no
   one-input experiments exist), all parameters together by bounded
   output-error least squares on every fit experiment.  Without one-input
   experiments the starts are the multivariable equation-error fit (D a
   scaled linear gain, A, B, Gamma row by row linear) and a linear start.

Constraints: per direct transfer ``B_jj + Gamma_jj >= 0`` and ``B_jj -
Gamma_jj >= 0`` (that is B > 0 and ``|Gamma| <= B``: the class for which the
Bouc-Wen state stays bounded, Ikhouane, Manosa & Rodellar, Systems &
Control Letters 56 (2007) 197-205), fitted as the two non-negative
parameters ``B + Gamma`` and ``B - Gamma``; every shape parameter is bounded
by :data:`SHAPE_MAX` per input range.  A fit that ends in a degenerate
corner (B ~ -Gamma: the loading branch never saturates; B at its bound: the
loop is a parallelogram that the samples cannot resolve; B ~ 0 with A ~ D:
the loop as a tiny curvature of a huge linear state) is not returned: the
next start is taken, and when none is left identify fails saying so.

Residuals are in normalised units (each output by its range); a constant
sensor offset per experiment and output is projected out unless
``offsets=False``; an unknown initial state (lab data) is fitted per
experiment, or reached from rest at 0 V (``initial_state="rest"``).
Fitting runs on path-decimated data (:func:`mbwpipe.paths.decimate_path`,
a step in fractions of each input's range, grown until at most
:data:`MAX_FIT_SAMPLES` samples remain), each kept sample weighted by the
samples it stands for, and on at most :data:`MAX_FIT_PATH` input ranges of
path; the fit quality is reported on every sample, with standard errors of
every parameter and warnings where the model explains little or the data
leave the saturation open.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, get_args

import numpy as np
from numba import njit
from numpy.typing import NDArray

from . import _threads
from ._arrays import column_ranges
from ._kernels import path_kernel
from ._lsq import SOLVERS, LSQResult, difference_columns, parallel_columns
from .errors import IdentificationError, InputError
from .formats.params import ParamsFile
from .formats.recording import Experiment, Recording
from .model import BoucWenParams, change_units, free_entries, simulate, simulate_state
from .paths import decimate_path, external_loops
from ._progress import Progress, counted
from ._choices import InitialState as InitialState, Method as Method  # the command line's names
from ._choices import Structure as Structure
from .dynamics import DynamicModel, periodic_state, simulate_dynamic

FloatArray = NDArray[np.float64]

#: Convention for the undetermined split of D_ij - A_ij (i != j) when only
#: one-input-at-a-time data exist: the coupling carries the same share of
#: hysteretic gain as the direct transfer of its input, A_ij / D_ij =
#: A_jj / D_jj.  This is exact for a coupling caused by a misaligned sensor
#: or electrode (the coupled output is a scaled copy of the direct one); for
#: inputs without direct hysteresis (j >= n) A_ij = 0.
SPLIT_CONVENTION = "proportional: A_ij / D_ij = A_jj / D_jj for i != j (A_ij = 0 where j has no direct transfer)"
METHODS: tuple[str, ...] = get_args(Method)
INITIAL_STATES: tuple[str, ...] = get_args(InitialState)
NULL_RTOL = 1e-6  # singular value ratio under which a direction counts as undetermined
TOL = 1e-8  # relative tolerance of the nonlinear fits (cost, step, gradient)
DECIMATE_STEP = 0.005  # default path step of the fit data, fraction of each input's range
MAX_FIT_SAMPLES = 100_000  # the path step doubles until the fit data are at most this long
MAX_FIT_PATH = 150.0  # input ranges of path (summed over inputs and experiments) a joint fit integrates at most
SHAPE_MAX = 200.0  # bound of |B|, |Gamma| and B +- Gamma times the input range (state settles in 0.5 % of it)
DEGENERATE_RATIO = 1e-3  # (B + Gamma) / (B - Gamma) below this: the loading branch never saturates
SHAPE_TINY = 1e-2  # B +- Gamma times the input range both below this: A and D grow together, B -> 0
SHAPE_GRID = np.geomspace(0.05, 60.0, 9)  # B + Gamma and B - Gamma times the input range, for the direct grid
N_GRID_STARTS = 3  # distinct grid cells refined by nonlinear least squares
RIDGE_CORRELATION = 0.999  # |corr(D_jj, A_jj)| above this: warn that the saturation is not determined
EXPLAINED_WARN = 0.99  # an output whose static model explains less of its variance is flagged
#: ``initial_state="auto"`` on lab records keeps the history ``rest`` unless its residual energy (the cost
#: fitted) is more than this many times that of a free initial state per record (its RMS error twice).  A
#: wrong history leaves a misfit after the record's start that a free state removes almost entirely (21 to
#: 740 times less energy on simulated one-amplitude records cut mid-loop, 5 to 57 times with creep and a
#: sensor delay besides); model-class misfit that a free
#: state merely absorbs at the start gains much less (1.09 on the measured P-885 record, which starts with a
#: step from rest; up to 2.1 on simulated records from rest with 1 to 4 % creep and a one-sample sensor
#: delay, whose models from rest predicted other amplitudes 1.6 to 2.5 times better).  The factor lies
#: between the two groups (docs/guide/identify.md gives where they overlap).
REST_REJECT_RATIO = 4.0
STRUCTURES = get_args(Structure)
#: ``structure="auto"`` fits the dynamic structures when the static model explains less than this share of some
#: output's variance over every experiment (and the recording holds periodic multisines).
STATIC_ENOUGH = 0.90
#: The wall-clock budget of an identification with dynamics when none is given, s.
DYNAMIC_SECONDS = 600.0
#: In ``structure="auto"``, the static model's fit (which decides) gets at most this share of the budget.
STATIC_CHECK_SHARE = 0.1


@dataclass(frozen=True)
class IdentifyOptions:
    """Settings of :func:`identify`.

    Parameters
    ----------
    method : {"auto", "staged", "joint"}
        ``auto``: staged, then a joint refinement if any experiment moves
        several inputs; ``staged``: the paper's procedure only; ``joint``:
        staged start (if possible), then a joint fit on all experiments.
    experiments : tuple of str, optional
        Names of the experiments to use (default all).
    decimate : float
        Path step of the decimation used for fitting, as a fraction of each
        input's range (0: no decimation; the step still grows past
        :data:`MAX_FIT_SAMPLES`).
    offsets : bool
        Treat a constant offset per experiment and output as nuisance.
    initial_state : {"auto", "zero", "rest", "fit"}
        ``zero``: h = 0 at each experiment's first sample (a depoled or
        simulated actuator); ``rest``: h = 0 at 0 V before each experiment,
        whose first command is reached by a jump from 0 V (a record that
        starts with a command step from rest); ``fit``: the initial state of
        each experiment is a parameter (measured data, unknown history);
        ``auto``: ``zero`` for simulated recordings; for lab ones ``rest``
        unless the records reject it, then ``fit`` (both are fitted: a
        degenerate ``rest`` fit, or a residual energy above
        :data:`REST_REJECT_RATIO` times the free state's, rejects it; the reasoning
        is in :func:`identify`).
    max_nfev : int
        Evaluation budget of each nonlinear least-squares problem.
    max_seconds : float, optional
        Wall-clock budget of the whole identification, s: a fit still
        running then stops at its best point and says so.
    solver : {"lm", "trf"}
        ``lm``: the own Levenberg-Marquardt (default: faster on these
        problems in ``make bench``, same optimum); ``trf``: scipy's
        trust-region reflective least squares.
    structure : {"auto", "static", "cascade", "feedback"}
        ``static``: the paper's model; ``cascade`` or ``feedback``: the
        hysteresis joined to linear dynamics (:mod:`mbwpipe.dynamics`),
        identified from the periodic experiments; ``auto``: static, unless
        it explains less than :data:`STATIC_ENOUGH` of some output's
        variance over every experiment and the recording has periodic
        experiments: then both dynamic structures, the one that predicts
        the validation records best kept.
    order : int, optional
        Order of the linear dynamics (default: chosen on validation
        records among :data:`mbwpipe._dynfit.ORDERS`).
    """

    method: str = "auto"
    experiments: tuple[str, ...] | None = None
    decimate: float = DECIMATE_STEP
    offsets: bool = True
    initial_state: str = "auto"
    max_nfev: int = 2000
    max_seconds: float | None = None
    solver: str = "lm"
    structure: str = "auto"
    order: int | None = None

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise InputError(f"structure must be one of {', '.join(STRUCTURES)}, got {self.structure!r}")
        if self.order is not None and not (isinstance(self.order, int) and 1 <= self.order <= 200):
            raise InputError(f"order must be an integer from 1 to 200, got {self.order!r}")
        if self.method not in METHODS:
            raise InputError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.initial_state not in INITIAL_STATES:
            raise InputError(f"initial_state must be one of {', '.join(INITIAL_STATES)}, got {self.initial_state!r}")
        if self.solver not in SOLVERS:
            raise InputError(f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        if not (0 <= self.decimate < 0.5 and np.isfinite(self.decimate)):
            raise InputError("decimate must be a fraction of the input range in [0, 0.5)")
        if self.max_nfev < 10:
            raise InputError("max_nfev must be at least 10")
        if self.max_seconds is not None and not (self.max_seconds > 0 and np.isfinite(self.max_seconds)):
            raise InputError("max_seconds must be a positive number of seconds")


@dataclass(frozen=True)
class IdentifyResult:
    """Identified parameters and their diagnostics (all JSON-serialisable but ``params``).

    Parameters
    ----------
    params : BoucWenParams
        The identified model, inputs in V and outputs in µm.
    fit : dict
        :func:`fit_quality` on the experiments used (but ``outputs``, which
        is ``explained``), with ``parameter_errors``
        (standard errors, D-A correlations), the warnings of the fit and,
        when states were set, ``initial_states_um``.
    identifiability : dict
        Rank, condition and undetermined directions of the fit, the
        ``method`` run (staged, joint or staged+joint) and the
        ``split_convention``.
    stages : list of dict
        One entry per stage (data preparation, then each fit), as written
        to the parameter file's provenance.
    initial_states : dict
        Per experiment name, the state h at its first sample, µm (n values);
        empty when every record starts from h = 0.
    explained : dict
        Per output, the share of its variance the model explains over every
        experiment of ``fit`` (:func:`fit_quality`'s ``outputs``; None for
        an output that never moves): the command's summary line gives it,
        the parameter file does not (its fit report keeps its keys).
    dynamics : DynamicModel, optional
        The whole model when it has linear dynamics (``params`` is then its
        hysteresis); None for a static model.
    """

    params: BoucWenParams
    fit: dict[str, Any]
    identifiability: dict[str, Any]
    stages: list[dict[str, Any]] = field(default_factory=list)
    initial_states: dict[str, list[float]] = field(default_factory=dict)  # µm per experiment (fitted ones)
    explained: dict[str, float | None] = field(default_factory=dict)
    dynamics: DynamicModel | None = None  # the whole model when it has dynamics (params is its hysteresis)


# --------------------------------------------------------------------------
# data preparation: normalised coordinates
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Units:
    """Per input and output, how many V or µm one normalised unit is (the ranges in the recording)."""

    u: FloatArray  # (k,) V
    y: FloatArray  # (n,) µm

    def to_model(self, p: BoucWenParams) -> BoucWenParams:
        """Normalised parameters -> parameters in V and µm."""
        return change_units(p, input_scale=1.0 / self.u, output_scale=1.0 / self.y)

    def from_model(self, p: BoucWenParams) -> BoucWenParams:
        return change_units(p, input_scale=self.u, output_scale=self.y)


@dataclass(frozen=True)
class _Data:
    name: str
    U: FloatArray  # decimated, normalised (M, k)
    Y: FloatArray  # decimated, normalised (M, n)
    excited: tuple[int, ...]
    full: Experiment  # in V and µm
    w: FloatArray  # (M,) residual weights: sqrt of the number of samples each kept sample stands for


def _represented(idx: NDArray[np.int64], U: FloatArray) -> FloatArray:
    """How many samples of the path ``U`` (N, k) each kept sample ``idx`` stands for (sums to N).

    Each sample goes to the kept sample nearest along the path (L1 path
    length): the model is rate-independent, so a sample's input is that of
    its path neighbour, and a hold before a jump counts for the sample before
    the jump, not for the one after it.
    """
    s = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(U, axis=0)).sum(axis=1))])
    gap = np.clip(np.searchsorted(idx, np.arange(len(s)), side="right") - 1, 0, len(idx) - 2)
    lo, hi = idx[gap], idx[np.minimum(gap + 1, len(idx) - 1)]
    # strictly nearer to the next kept sample, by more than rounding (ties, as on a ramp, go to the earlier one)
    to_hi = (s[hi] - s) < (s - s[lo]) - 1e-9 * (s[hi] - s[lo])
    owner = np.where(to_hi, gap + 1, gap)
    return np.bincount(owner, minlength=len(idx)).astype(np.float64)


def _weighted_offset(r: FloatArray, w: FloatArray) -> FloatArray:
    """``r`` (M, c) less its weighted mean per column (the offset least squares would fit)."""
    w2 = w * w
    return r - (w2 @ r) / w2.sum()


def _units(rec: Recording, exps: Sequence[Experiment]) -> _Units:
    ru = np.asarray(rec.input_ranges_v, dtype=np.float64)
    ry = np.max([column_ranges(e.Y) for e in exps], axis=0)
    return _Units(u=np.where(ru > 0, ru, 1.0), y=np.where(ry > 0, ry, 1.0))


def _prepare(rec: Recording, opts: IdentifyOptions) -> tuple[list[_Data], _Units, float, float, list[str]]:
    """The fit experiments (external loops, multi-input records), normalised, cut and decimated.

    Also returns the units, the path step used, the share of each fit record
    kept (:func:`_within_budget`) and the names of every experiment that
    moves an input (the fit quality is reported on all of them).
    """
    exps = rec.experiments
    if opts.experiments is not None:
        names = set(opts.experiments)
        unknown = names - {e.name for e in exps}
        if unknown:
            raise InputError(f"no experiment(s) {', '.join(sorted(unknown))} in the recording")
        exps = tuple(e for e in exps if e.name in names)
    units = _units(rec, exps)
    moving = [(e, rec.moved_inputs(e)) for e in exps]
    moving = [(e, m) for e, m in moving if m]
    if not moving:
        raise IdentificationError("no experiment moves any input: nothing to identify from")
    indexed = [(e, tuple(rec.inputs.index(x) for x in m)) for e, m in moving]
    fit = {e.name for e in _fit_experiments(indexed)}
    normal = [(e, m, e.U / units.u, e.Y / units.y) for e, m in indexed if e.name in fit]
    normal, share = _within_budget(normal)
    rest = opts.initial_state == "rest"
    if rest:  # a sample at 0 V before each record (h = 0 there), weighted 0: the model jumps to the first command
        normal = [(e, m, np.vstack([np.zeros((1, u.shape[1])), u]), np.vstack([y[:1], y])) for e, m, u, y in normal]
    step = opts.decimate
    while True:
        idx = [decimate_path(u, step_v=step) for _e, _m, u, _y in normal]
        if sum(len(i) for i in idx) <= MAX_FIT_SAMPLES:
            break
        step = 2 * step if step > 0 else DECIMATE_STEP / 8  # dense turning points (multisines) or long records
    # weights make the decimated fit stand for the least-squares fit on every sample, the figure reported
    out = []
    for (e, m, u, y), i in zip(normal, idx):
        count = _represented(i, u)
        if rest:
            count[0] -= 1.0  # the added sample stands for nothing
        out.append(_Data(e.name, u[i], y[i], m, e, np.sqrt(count)))
    return out, units, step, share, [e.name for e, _m in moving]


def _largest(data: Sequence[_Data], j: int) -> list[_Data]:
    """One-input experiments on input j at (within 10 % of) their largest amplitude: the external loops."""
    return external_loops([d for d in data if d.excited == (j,)], j, lambda d: (d.full.t, d.full.U))


def _fit_set(data: Sequence[_Data]) -> list[_Data]:
    """Experiments a fit uses: the external loop of each input and every multi-input experiment.

    Smaller one-input loops (the paper's internal loops, Fig. 8) are kept
    for validation, as in the paper.
    """
    chosen = {e.name for e in _fit_experiments([(d.full, d.excited) for d in data])}
    return [d for d in data if d.name in chosen]


_Raw = tuple[Experiment, tuple[int, ...], FloatArray, FloatArray]  # experiment, moved inputs, normalised U, Y


def _within_budget(normal: Sequence[_Raw]) -> tuple[list[_Raw], float]:
    """The fit experiments ``normal`` cut to :data:`MAX_FIT_PATH` input ranges of path: each keeps its first part.

    The cost of a simulation grows with the path it integrates, not with the
    number of samples (a long step is cut into sub-steps), so this bounds the
    cost of every fit whatever the recording's length.  Every fit experiment
    (external loops, multi-input records) keeps the same share; nothing is
    cut below the budget, and the fit quality is still reported on every
    sample.
    """
    paths = {e.name: np.concatenate([[0.0], np.cumsum(np.abs(np.diff(u, axis=0)).sum(axis=1))])
             for e, _m, u, _y in normal}
    total = sum(float(p[-1]) for p in paths.values())
    if total <= MAX_FIT_PATH:
        return list(normal), 1.0
    share = MAX_FIT_PATH / total
    out = []
    for e, m, u, y in normal:
        if e.name in paths:
            p = paths[e.name]
            end = max(int(np.searchsorted(p, share * p[-1], side="right")), 8)
            u, y = u[:end], y[:end]
        out.append((e, m, u, y))
    return out, share


def _fit_experiments(items: Sequence[tuple[Experiment, tuple[int, ...]]]) -> list[Experiment]:
    """The experiments of :func:`_fit_set`, from (experiment, moved inputs) pairs."""
    chosen: set[str] = set()
    for j in {m[0] for _e, m in items if len(m) == 1}:
        singles = [e for e, m in items if m == (j,)]
        chosen |= {e.name for e in external_loops(singles, j, lambda e: (e.t, e.U))}
    chosen |= {e.name for e, m in items if len(m) > 1}
    return [e for e, _m in items if e.name in chosen]


# --------------------------------------------------------------------------
# parameter vector (normalised units)
# --------------------------------------------------------------------------

_FIELDS = ("D", "A", "B", "Gamma")


@dataclass(frozen=True)
class _Layout:
    """Which entries of (D, A, B, Gamma) are free, in normalised units.

    For a direct cell (j, j) with j < min(n, k) the B and Gamma entries of
    the vector hold ``B + Gamma`` and ``B - Gamma`` (both >= 0, see the
    module docstring); every other entry is the matrix entry itself.  After
    the model entries come, when fitted, the initial states of the
    experiments (n per experiment, normalised).
    """

    n: int
    k: int
    mask: NDArray[np.bool_]  # (4, n, k)
    n_states: int = 0  # experiments with a fitted initial state

    @classmethod
    def full(cls, n: int, k: int, n_states: int = 0) -> _Layout:
        return cls(n, k, free_entries(n, k), n_states)

    @property
    def cells(self) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        f, i, j = np.nonzero(self.mask)
        return f, i, j

    @property
    def n_model(self) -> int:
        return int(self.mask.sum())

    @property
    def size(self) -> int:
        return self.n_model + self.n * self.n_states

    def names(self, inputs: Sequence[str], outputs: Sequence[str]) -> list[str]:
        """Names of the model entries, in the physical coordinates (D, A, B, Gamma)."""
        f, i, j = self.cells
        return [f"{_FIELDS[a]}[{outputs[b]},{inputs[c]}]" for a, b, c in zip(f, i, j)]

    def _direct(self) -> NDArray[np.bool_]:
        f, i, j = self.cells
        return (f >= 2) & (i == j)

    def pack(self, p: BoucWenParams, states: FloatArray | None = None) -> FloatArray:
        stack = np.stack([p.D, p.A, p.B, p.Gamma])
        m = min(self.n, self.k)
        for c in range(m):
            b, g = stack[2, c, c], stack[3, c, c]
            stack[2, c, c], stack[3, c, c] = b + g, b - g
        theta = stack[self.mask]
        st = np.zeros(self.n * self.n_states) if states is None else np.asarray(states, dtype=np.float64).ravel()
        return np.concatenate([theta, st])

    def unpack(self, theta: FloatArray, base: BoucWenParams) -> BoucWenParams:
        D, A, B, G = self.matrices(theta, base)
        return BoucWenParams(D=D, A=A, B=B, Gamma=G, inputs=base.inputs, outputs=base.outputs)

    def matrices(self, theta: FloatArray, base: BoucWenParams) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(D, A, B, Gamma) of the vector as contiguous arrays, without building (and validating) a model."""
        stack = np.stack([base.D, base.A, base.B, base.Gamma])
        stack[self.mask] = theta[: self.n_model]
        for c in range(min(self.n, self.k)):
            s, d = stack[2, c, c], stack[3, c, c]
            stack[2, c, c], stack[3, c, c] = 0.5 * (s + d), 0.5 * (s - d)
        return stack[0], stack[1], stack[2], stack[3]

    def states(self, theta: FloatArray) -> FloatArray:
        return theta[self.n_model:].reshape(self.n_states, self.n)

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        f, _i, _j = self.cells
        lb = np.where(f >= 2, -SHAPE_MAX, -np.inf)
        ub = np.where(f >= 2, SHAPE_MAX, np.inf)
        lb[self._direct()] = 0.0
        tail = np.full(self.n * self.n_states, np.inf)
        return np.concatenate([lb, -tail]), np.concatenate([ub, tail])

    def to_matrices(self) -> FloatArray:
        """(4 n k, size) matrix mapping the vector to the stacked (D, A, B, Gamma) entries."""
        T = np.zeros((4 * self.n * self.k, self.size))
        f, i, j = self.cells
        flat = np.ravel_multi_index((f, i, j), (4, self.n, self.k))
        for col, (a, b, c, row) in enumerate(zip(f, i, j, flat)):
            if a >= 2 and b == c:
                sign = 1.0 if a == 2 else -1.0  # B = (s + d)/2, Gamma = (s - d)/2
                T[np.ravel_multi_index((2, b, c), (4, self.n, self.k)), col] = 0.5
                T[np.ravel_multi_index((3, b, c), (4, self.n, self.k)), col] = 0.5 * sign
            else:
                T[row, col] = 1.0
        return T


# --------------------------------------------------------------------------
# residuals and Jacobians
# --------------------------------------------------------------------------

_PENALTY = 1e3  # residual of a diverged simulation (normalised units)


@njit(cache=True, nogil=True)
def _weighted_residual(Y: FloatArray, Ysim: FloatArray, w: FloatArray, wn: FloatArray, offsets: bool,
                       out: FloatArray) -> None:
    """``out[q n + i] = w_q (Y - Ysim - offset_i)[q, i]``, offset the weighted mean (weights ``wn``) if asked."""
    M, n = Y.shape
    for i in range(n):
        off = 0.0
        if offsets:
            for q in range(M):
                off += wn[q] * (Y[q, i] - Ysim[q, i])
        for q in range(M):
            out[q * n + i] = w[q] * (Y[q, i] - Ysim[q, i] - off)


class _Problem:
    """Output error of the (normalised) model on the fit data, as a function of the parameter vector."""

    def __init__(self, layout: _Layout, base: BoucWenParams, data: Sequence[_Data], offsets: bool) -> None:
        self.layout, self.base, self.data, self.offsets = layout, base, list(data), offsets
        sizes = [d.Y.size for d in self.data]
        self.bounds_rows = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.wn = [d.w * d.w / float(d.w @ d.w) for d in self.data]
        self.kernel = path_kernel(layout.n, layout.k)
        self.no_states = np.empty((1, layout.n))  # a one-row H: the kernel writes no states

    def _h0(self, theta: FloatArray, e: int) -> FloatArray:
        if self.layout.n_states:
            return np.ascontiguousarray(self.layout.states(theta)[e])
        return np.zeros(self.layout.n)

    def _one(self, mats: tuple[FloatArray, ...], e: int, h0: FloatArray, out: FloatArray) -> None:
        d = self.data[e]
        Ysim = np.empty_like(d.Y)
        self.kernel(*mats, d.U, h0, self.no_states, Ysim)
        _weighted_residual(d.Y, Ysim, d.w, self.wn[e], self.offsets, out)

    def residual(self, theta: FloatArray) -> FloatArray:
        mats = self.layout.matrices(theta, self.base)
        out = np.empty(int(self.bounds_rows[-1]))
        for e in range(len(self.data)):
            self._one(mats, e, self._h0(theta, e), out[self.bounds_rows[e]:self.bounds_rows[e + 1]])
        if not np.all(np.isfinite(out)):
            out = np.full_like(out, _PENALTY)
        return out

    def jacobian(self, theta: FloatArray, f0: FloatArray) -> FloatArray:
        """Forward differences; a fitted initial state moves only its own experiment's rows."""
        lay = self.layout
        lb, ub = lay.bounds()
        steps = 1e-7 * np.maximum(np.abs(theta), 1e-3)
        steps = np.where(theta + steps > ub, -steps, steps)
        J = np.zeros((f0.size, theta.size), order="F")  # columns contiguous: each is written at once
        columns = difference_columns(self.residual, theta, steps[: lay.n_model], f0=f0)
        parallel_columns(columns, J[:, : lay.n_model])  # a view: fills J
        if lay.n_states:
            mats = lay.matrices(theta, self.base)
            for e in range(len(self.data)):
                a, b = self.bounds_rows[e], self.bounds_rows[e + 1]
                h0 = self._h0(theta, e)
                part = np.empty(b - a)
                for i in range(lay.n):
                    c = lay.n_model + e * lay.n + i
                    h = h0.copy()
                    h[i] += steps[c]
                    self._one(mats, e, h, part)
                    J[a:b, c] = (part - f0[a:b]) / steps[c]
        return J

    def solve(self, x0: FloatArray, opts: IdentifyOptions, deadline: float | None) -> LSQResult:
        lb, ub = self.layout.bounds()
        left = None if deadline is None else max(deadline - time.perf_counter(), 1e-3)
        return SOLVERS[opts.solver](self.residual, self.jacobian, x0, lb, ub, max_nfev=opts.max_nfev,
                                    max_seconds=left, tol=TOL)


TIE_RTOL = 1e-6  # starts whose costs differ by less are the same optimum: the earlier start is kept


def _better(cost: float, best: float) -> bool:
    """Whether a later start beats the best so far; near ties keep the earlier one, whatever the rounding."""
    return cost < best * (1.0 - TIE_RTOL)


def _rms_of_range(res: LSQResult, data: Sequence[_Data]) -> float:
    """RMS output error of a fit in units of each output's range (the weights stand for every sample)."""
    n = data[0].Y.shape[1]
    return float(np.sqrt(2 * res.cost / (n * sum(float(d.w @ d.w) for d in data))))


def _degenerate(p: BoucWenParams) -> str | None:
    """Why a (normalised) model sits in a degenerate corner, or None."""
    for c in range(min(p.shape)):
        s, d = p.B[c, c] + p.Gamma[c, c], p.B[c, c] - p.Gamma[c, c]
        name = f"{p.outputs[c]}<-{p.inputs[c]}"
        if max(s, d) >= 0.99 * SHAPE_MAX:
            return (f"{name}: B - Gamma or B + Gamma at its bound ({SHAPE_MAX:g} per input range): the loop "
                    "switches branches faster than the samples resolve")
        if s <= DEGENERATE_RATIO * max(d, 1e-300):
            return f"{name}: B ~ -Gamma (B + Gamma = {s:.3g}, B - Gamma = {d:.3g} per input range): the state never saturates"
        if max(s, d) < SHAPE_TINY:
            return (f"{name}: B ~ 0 and A ~ D (B +- Gamma below {SHAPE_TINY:g} per input range, A/D = "
                    f"{p.A[c, c] / p.D[c, c]:.4g}): the loop is a small curvature of a huge linear state")
    return None


def _reasons(tried: Sequence[dict[str, Any]]) -> str:
    """The distinct reasons why the starts were refused, each with the starts that ended there."""
    groups: dict[str, list[str]] = {}
    for t in tried:
        groups.setdefault(t["degenerate"] or t.get("message") or "no finite fit", []).append(t["start"])
    return "; ".join(f"{', '.join(starts)}: {why}" for why, starts in groups.items())


def _hint(fit_h0: bool) -> str:
    first = "" if fit_h0 else "if the records do not start from a depoled state, try initial_state='fit'; "
    return first + ("if the output is not a rate-independent hysteresis of the input (dynamics, a wrong time base "
                    "or unit), the model class is wrong: mbwpipe diagnose REC without --params says what the output is "
                    "(from a linear core)")


# --------------------------------------------------------------------------
# stage 1: direct transfers (Eq. 10)
# --------------------------------------------------------------------------


def _siso(theta: FloatArray, ins: str, outs: str) -> BoucWenParams:
    D, A, B, G = theta
    return BoucWenParams(D=np.array([[D]]), A=np.array([[A]]), B=np.array([[B]]), Gamma=np.array([[G]]),
                         inputs=(ins,), outputs=(outs,))


def _linear_in_gains(us: Sequence[FloatArray], ys: Sequence[FloatArray], gs: Sequence[FloatArray],
                     ws: Sequence[FloatArray], offsets: bool) -> tuple[float, float, float]:
    """(cost, D, A) of ``y = D u - A g`` (plus an offset per experiment) by weighted linear least squares."""
    cols = []
    rhs = []
    for u, y, g, w in zip(us, ys, gs, ws):
        X = np.column_stack([u, -g])
        yy = y[:, None]
        if offsets:
            X, yy = _weighted_offset(X, w), _weighted_offset(yy, w)
        cols.append(X * w[:, None])
        rhs.append(yy[:, 0] * w)
    X, yv = np.vstack(cols), np.concatenate(rhs)
    coef, *_ = np.linalg.lstsq(X, yv, rcond=None)
    r = yv - X @ coef
    return 0.5 * float(r @ r), float(coef[0]), float(coef[1])


def _shape_grid(data: Sequence[_Data], j: int, offsets: bool) -> list[tuple[float, FloatArray]]:
    """Cost of every (B + Gamma, B - Gamma) grid cell with (D, A) solved exactly; sorted, best first."""
    kern = path_kernel(1, 1)
    us = [np.ascontiguousarray(d.U[:, [j]]) for d in data]
    ys = [d.Y[:, j] for d in data]
    one, zero, h0 = np.ones((1, 1)), np.zeros((1, 1)), np.zeros(1)
    Hd = np.empty((1, 1))
    out = []
    for s in SHAPE_GRID:
        for dd in SHAPE_GRID:
            B, G = np.array([[0.5 * (s + dd)]]), np.array([[0.5 * (s - dd)]])
            gs = []
            for u in us:
                y = np.empty_like(u)
                kern(zero, one, B, G, u, h0, Hd, y)  # y = 0 u - h with A = 1: g = -y
                gs.append(-y[:, 0])
            cost, D, A = _linear_in_gains([u[:, 0] for u in us], ys, gs, [d.w for d in data], offsets)
            # h(A) = A g for A > 0; for A < 0 it is the model with Gamma of opposite sign (Eq. 4)
            Gs = G[0, 0] if A >= 0 else -G[0, 0]
            out.append((cost, np.array([D, A, B[0, 0], Gs])))
    out.sort(key=lambda c: c[0])
    return out


def _equation_error_start(u: FloatArray, y: FloatArray) -> FloatArray | None:
    """Start for (D, A, B, Gamma) of a SISO loop (normalised) from the linear state equation.

    For fixed D, ``h = D u - y`` and per path step ``dh = A du - B |du| h - Gamma du |h|``
    is linear in (A, B, Gamma); D is scanned around the mean slope.
    """
    idx = decimate_path(u[:, None], step_v=0.01 * float(np.ptp(u)))
    uu, yy = u[idx], y[idx]
    du = np.diff(uu)
    slope = float(np.polyfit(uu, yy, 1)[0]) if len(uu) > 2 else 0.0
    if slope == 0 or len(du) < 4:
        return None
    best: tuple[float, FloatArray] | None = None
    for factor in np.geomspace(1.02, 6.0, 80):
        D = slope * factor
        h = D * uu - yy
        hm = 0.5 * (h[1:] + h[:-1])
        X = np.column_stack([du, -np.abs(du) * hm, -du * np.abs(hm)])
        dh = np.diff(h)
        try:
            coef, *_ = np.linalg.lstsq(X, dh, rcond=None)
        except np.linalg.LinAlgError:
            continue
        cost = float(np.sum((X @ coef - dh) ** 2))
        if best is None or cost < best[0]:
            best = (cost, np.array([D, *coef]))
    return None if best is None else best[1]


def _project_shape(theta: FloatArray) -> FloatArray:
    """(D, A, B, Gamma) moved into the bounded class: B +- Gamma in [small, SHAPE_MAX / 2]."""
    D, A, B, G = theta
    s = float(np.clip(B + G, 0.05, 0.5 * SHAPE_MAX))
    d = float(np.clip(B - G, 0.05, 0.5 * SHAPE_MAX))
    return np.array([D, A, 0.5 * (s + d), 0.5 * (s - d)])


def _fit_direct(j: int, data: Sequence[_Data], rec: Recording, opts: IdentifyOptions, fit_h0: bool,
                deadline: float | None) -> tuple[FloatArray, dict[str, float], dict[str, Any]]:
    """(D, A, B, Gamma) of the direct transfer j (normalised), the initial states, stage info."""
    used = _largest(data, j)
    ins, outs = rec.inputs[j], rec.outputs[j]
    if np.ptp(np.concatenate([d.Y[:, j] for d in used])) == 0:
        raise IdentificationError(f"direct transfer {outs}<-{ins}: the output does not move")
    sisodata = [_Data(d.name, np.ascontiguousarray(d.U[:, [j]]), np.ascontiguousarray(d.Y[:, [j]]), (0,), d.full, d.w)
                for d in used]
    grid = _shape_grid(used, j, opts.offsets)
    starts: list[tuple[str, FloatArray]] = []
    cells: list[FloatArray] = []
    for _cost, th in grid:
        s, dd = th[2] + abs(th[3]), th[2] - abs(th[3])
        if any(abs(np.log(s / c[0])) < 0.6 and abs(np.log(max(dd, 1e-9) / c[1])) < 0.6 for c in cells):
            continue  # a neighbour of a cell already taken: the same basin
        cells.append(np.array([s, max(dd, 1e-9)]))
        starts.append((f"grid {len(starts) + 1}", th))
        if len(starts) == N_GRID_STARTS:
            break
    ee = _equation_error_start(used[0].U[:, j], used[0].Y[:, j])
    if ee is not None and np.all(np.isfinite(ee)):
        starts.append(("equation error", _project_shape(ee)))
    layout = _Layout.full(1, 1, len(sisodata) if fit_h0 else 0)
    problem = _Problem(layout, _siso(np.zeros(4), ins, outs), sisodata, opts.offsets)
    tried = []
    best: tuple[LSQResult, FloatArray] | None = None
    for label, th0 in starts:
        res = problem.solve(layout.pack(_siso(th0, ins, outs)), opts, deadline)
        model = layout.unpack(res.x, problem.base)
        theta = np.array([model.D[0, 0], model.A[0, 0], model.B[0, 0], model.Gamma[0, 0]])
        rms = _rms_of_range(res, sisodata)
        why = _degenerate(model)
        tried.append({"start": label, "rms_of_range": rms, "converged": res.converged, "nfev": res.nfev,
                      "degenerate": why})
        if why is None and np.all(np.isfinite(res.x)) and not np.all(res.fun == _PENALTY) and \
                (best is None or _better(res.cost, best[0].cost)):
            best = (res, theta)
    if best is None:
        raise IdentificationError(f"direct transfer {outs}<-{ins}: every start ended in a degenerate corner "
                                  f"({_reasons(tried)}); {_hint(fit_h0)}")
    res, theta = best
    h0 = layout.states(res.x)[:, 0] if fit_h0 else np.zeros(len(sisodata))
    info = {"stage": f"direct {outs}<-{ins}", "experiments": [d.name for d in used], "nfev": int(res.nfev),
            "message": res.message, "converged": res.converged, "starts": tried,
            "grid": f"{len(SHAPE_GRID)}x{len(SHAPE_GRID)} cells of (B+Gamma, B-Gamma) x input range"}
    return theta, {d.name: float(v) for d, v in zip(used, h0)}, info


# --------------------------------------------------------------------------
# stage 2: coupling transfers (Eq. 13)
# --------------------------------------------------------------------------


def _coupling_regressors(theta_jj: FloatArray | None, u: FloatArray, h0: float) -> FloatArray:
    """Columns ``[U_j, phi_B, phi_G]`` (or ``[U_j]`` without direct state) along ``u`` (normalised)."""
    if theta_jj is None:
        return u[:, None]
    D, A, B, G = theta_jj
    p = BoucWenParams(D=np.array([[D], [0.0], [0.0]]), A=np.array([[A], [0.0], [0.0]]),
                      B=np.array([[B], [1.0], [0.0]]), Gamma=np.array([[G], [0.0], [1.0]]))
    H = simulate_state(p, u[:, None], h0=[h0, 0.0, 0.0])
    return np.column_stack([u, -H[:, 1], -H[:, 2]])


def _fit_couplings(j: int, theta_jj: FloatArray | None, h0s: dict[str, float], data: Sequence[_Data],
                   rec: Recording, opts: IdentifyOptions) -> tuple[dict[int, FloatArray], dict[str, Any]]:
    used = _largest(data, j)
    blocks = [(_coupling_regressors(theta_jj, d.U[:, j], h0s.get(d.name, 0.0)), d.Y, d.w) for d in used]
    out: dict[int, FloatArray] = {}
    for i in range(rec.n_outputs):
        if i == j and theta_jj is not None:
            continue
        Xs, ys = [], []
        for X, Y, w in blocks:
            y = Y[:, [i]]
            if opts.offsets:
                X, y = _weighted_offset(X, w), _weighted_offset(y, w)
            Xs.append(X * w[:, None])
            ys.append(y[:, 0] * w)
        coef, *_ = np.linalg.lstsq(np.vstack(Xs), np.concatenate(ys), rcond=None)
        out[i] = np.asarray(coef, dtype=np.float64)
    return out, {"stage": f"couplings <-{rec.inputs[j]}", "experiments": [d.name for d in used],
                 "method": "linear least squares"}


def _split(c: float, theta_jj: FloatArray | None) -> tuple[float, float]:
    """(D_ij, A_ij) with D_ij - A_ij = c under :data:`SPLIT_CONVENTION`."""
    if theta_jj is None or theta_jj[0] == 0:
        return c, 0.0
    rho = theta_jj[1] / theta_jj[0]
    if not np.isfinite(rho) or abs(1.0 - rho) < 0.05:
        return c, 0.0
    D = c / (1.0 - rho)
    return D, rho * D


def _staged(data: Sequence[_Data], rec: Recording, opts: IdentifyOptions, fit_h0: bool, deadline: float | None,
            stages: list[dict[str, Any]], say: Callable[[str], None]) -> tuple[BoucWenParams, set[int], dict[str, FloatArray]]:
    n, k = rec.n_outputs, rec.n_inputs
    m = min(n, k)
    D, A, B, G = (np.zeros((n, k)) for _ in range(4))
    covered: set[int] = set()
    states: dict[str, FloatArray] = {}
    for j in range(k):
        if not any(d.excited == (j,) for d in data):
            continue
        covered.add(j)
        theta_jj = None
        h0s: dict[str, float] = {}
        if j < m:
            say(f"direct transfer {rec.outputs[j]}<-{rec.inputs[j]} (Eq. 10)")
            theta_jj, h0s, info = _fit_direct(j, data, rec, opts, fit_h0, deadline)
            D[j, j], A[j, j], B[j, j], G[j, j] = theta_jj
            stages.append(info)
        say(f"couplings <-{rec.inputs[j]} (Eq. 13)")
        coefs, info = _fit_couplings(j, theta_jj, h0s, data, rec, opts)
        stages.append(info)
        for i, coef in coefs.items():
            D[i, j], A[i, j] = _split(float(coef[0]), theta_jj)
            if theta_jj is not None:
                B[i, j], G[i, j] = coef[1], coef[2]
        for name, v in h0s.items():
            states.setdefault(name, np.zeros(n))[j] = v
    return BoucWenParams(D=D, A=A, B=B, Gamma=G, inputs=rec.inputs, outputs=rec.outputs), covered, states


# --------------------------------------------------------------------------
# stage 3: joint fit
# --------------------------------------------------------------------------


def _linear_gain(data: Sequence[_Data]) -> FloatArray:
    """The (n, k) gain of a linear fit Y = G U + offset over the fit data (normalised units)."""
    U = np.vstack([d.U for d in data])
    Y = np.vstack([d.Y for d in data])
    coef, *_ = np.linalg.lstsq(np.column_stack([U, np.ones(len(U))]), Y, rcond=None)
    return np.asarray(coef[:-1].T, dtype=np.float64)


def _linear_start(data: Sequence[_Data], rec: Recording) -> BoucWenParams:
    """A start without one-input experiments: D from a linear fit, mild hysteresis (normalised units)."""
    Dl = _linear_gain(data)
    n, k = Dl.shape
    B = np.zeros((n, k))
    for i in range(min(n, k)):
        B[i, i] = 2.0
    return BoucWenParams(D=1.5 * Dl, A=0.5 * Dl, B=B, Gamma=np.zeros((n, k)), inputs=rec.inputs, outputs=rec.outputs)


def _equation_error_mimo(data: Sequence[_Data], rec: Recording) -> BoucWenParams | None:
    """Multivariable equation-error start (normalised): D = f x the linear gain, f scanned; A, B, Gamma by rows.

    For given D the state ``h = D U - Y`` is known and Eq. 4 per path step,
    ``dh_i = sum_j A_ij dU_j - B_ij |dU_j| h^_j - Gamma_ij dU_j |h^_j|``, is
    linear in row i of (A, B, Gamma).
    """
    Dl = _linear_gain(data)
    n, k = Dl.shape
    m = min(n, k)
    best: tuple[float, BoucWenParams] | None = None
    for factor in np.geomspace(1.05, 5.0, 30):
        D = factor * Dl
        rows_X, rows_dh = [], []
        for d in data:
            Y = d.Y - d.Y.mean(axis=0)
            h = d.U @ D.T - Y
            h = h - h.mean(axis=0)
            dU = np.diff(d.U, axis=0)
            hm = 0.5 * (h[1:, :m] + h[:-1, :m])
            rows_X.append(np.hstack([dU, -np.abs(dU[:, :m]) * hm, -dU[:, :m] * np.abs(hm)]))
            rows_dh.append(np.diff(h, axis=0))
        X, dh = np.vstack(rows_X), np.vstack(rows_dh)
        try:
            coef, *_ = np.linalg.lstsq(X, dh, rcond=None)
        except np.linalg.LinAlgError:
            continue
        cost = float(np.sum((X @ coef - dh) ** 2))
        A = coef[:k].T
        B = np.zeros((n, k))
        G = np.zeros((n, k))
        B[:, :m], G[:, :m] = coef[k:k + m].T, coef[k + m:].T
        if best is None or cost < best[0]:
            best = (cost, BoucWenParams(D=D, A=A, B=B, Gamma=G, inputs=rec.inputs, outputs=rec.outputs))
    if best is None:
        return None
    p = best[1]
    B, G = p.B.copy(), p.Gamma.copy()
    for c in range(m):
        s = float(np.clip(B[c, c] + G[c, c], 0.05, 0.5 * SHAPE_MAX))
        dd = float(np.clip(B[c, c] - G[c, c], 0.05, 0.5 * SHAPE_MAX))
        B[c, c], G[c, c] = 0.5 * (s + dd), 0.5 * (s - dd)
    lim = 0.5 * SHAPE_MAX
    return p.replace(B=np.clip(B, -lim, lim), Gamma=np.clip(G, -lim, lim))


def _fit_joint(starts: Sequence[tuple[str, BoucWenParams]], data: Sequence[_Data], opts: IdentifyOptions,
               states: dict[str, FloatArray] | None, deadline: float | None,
               stages: list[dict[str, Any]]) -> tuple[BoucWenParams, dict[str, FloatArray], _Problem, FloatArray,
                                                     FloatArray | None]:
    n, k = starts[0][1].shape
    layout = _Layout.full(n, k, len(data) if states is not None else 0)
    tried = []
    best: tuple[LSQResult, _Problem] | None = None
    for label, start in starts:
        problem = _Problem(layout, start, data, opts.offsets)
        st = None if states is None else np.array([states.get(d.name, np.zeros(n)) for d in data])
        res = problem.solve(layout.pack(start, st), opts, deadline)
        why = _degenerate(layout.unpack(res.x, start))
        tried.append({"start": label, "rms_of_range": _rms_of_range(res, data), "nfev": res.nfev,
                      "converged": res.converged, "message": res.message, "degenerate": why})
        ok = why is None and np.all(np.isfinite(res.x)) and not np.all(res.fun == _PENALTY)
        if ok and (best is None or _better(res.cost, best[0].cost)):
            best = (res, problem)
    if best is None:
        raise IdentificationError(f"joint fit of all {layout.n_model} parameters found no admissible model "
                                  f"({_reasons(tried)}); {_hint(states is not None)}")
    res, problem = best
    stages.append({"stage": "joint", "experiments": [d.name for d in data], "nfev": int(res.nfev), "njev": int(res.njev),
                   "converged": res.converged, "message": res.message, "starts": tried})
    fitted = layout.states(res.x) if layout.n_states else np.zeros((0, n))
    return (layout.unpack(res.x, problem.base), {d.name: fitted[e] for e, d in enumerate(data)} if layout.n_states
            else {}, problem, res.x, res.jac)


# --------------------------------------------------------------------------
# identifiability and standard errors
# --------------------------------------------------------------------------


def _sparse_basis(N: FloatArray) -> list[FloatArray]:
    """A sparse basis of the row space of ``N`` (reduced row echelon form), rows scaled to max 1."""
    M = np.array(N, dtype=float)
    rows, cols = M.shape
    r = 0
    for c in range(cols):
        if r == rows:
            break
        piv = r + int(np.argmax(np.abs(M[r:, c])))
        if abs(M[piv, c]) < 1e-8 * np.abs(M).max(initial=1.0):
            continue
        M[[r, piv]] = M[[piv, r]]
        M[r] /= M[r, c]
        for q in range(rows):
            if q != r:
                M[q] -= M[q, c] * M[r]
        r += 1
    out = []
    for v in M[:r]:
        v = np.where(np.abs(v) < 1e-6 * np.abs(v).max(), 0.0, v)
        out.append(v / np.abs(v).max())
    return out


def _physical_jacobian(problem: _Problem, theta: FloatArray, units: _Units,
                       jac: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """Jacobian of the normalised output error in the stacked (D, A, B, Gamma) entries, physical units.

    ``jac``: the solver's last Jacobian in the parameter vector, if any (else evaluated at ``theta``).
    Returns (J, factor) with ``factor`` the physical size of one normalised unit of each entry.
    """
    lay = problem.layout
    Jt = (problem.jacobian(theta, problem.residual(theta)) if jac is None else jac)[:, : lay.n_model]
    T = lay.to_matrices()[:, : lay.n_model]
    f, i, j = lay.cells
    # theta -> stacked entries is T (invertible on the free entries); chain rule: J_entries = J_theta T^-1
    rows = np.ravel_multi_index((f, i, j), (4, lay.n, lay.k))
    Tm = T[rows]
    Je = Jt @ np.linalg.inv(Tm)
    gain = units.y[i] / units.u[j]
    shape = np.where(j < min(lay.n, lay.k), units.y[i] / (units.u[j] * units.y[np.minimum(j, lay.n - 1)]),
                     1.0 / units.u[j])
    factor = np.where(f < 2, gain, shape)
    return Je / factor, factor


def _identifiability(problem: _Problem, theta: FloatArray, units: _Units, rec: Recording, n_data: int,
                     jac: FloatArray | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """Rank, null directions and parameter standard errors at the optimum."""
    lay = problem.layout
    names = lay.names(rec.inputs, rec.outputs)
    J, factor = _physical_jacobian(problem, theta, units, jac)
    norms = np.linalg.norm(J, axis=0)
    top = float(norms.max(initial=0.0))
    live = [c for c in range(len(names)) if norms[c] > 1e-9 * top]
    unexcited = [names[c] for c in range(len(names)) if norms[c] <= 1e-9 * top]
    Jn = J[:, live] / norms[live]
    _, s, Vt = np.linalg.svd(Jn, full_matrices=False)
    rel = s / s[0]
    null = rel < NULL_RTOL
    nulls = []
    for v in _sparse_basis(Vt[null] / norms[live]):
        terms = [(names[live[c]], float(v[c])) for c in np.flatnonzero(np.abs(v) > 0.05)]
        desc = " ".join(f"{'+' if c >= 0 else '-'}{abs(c):.3g}*{nm}" for nm, c in terms)
        entry: dict[str, Any] = {"direction": desc, "terms": {nm: c for nm, c in terms}}
        if len(terms) == 2 and {t[0].split("[")[0] for t in terms} == {"D", "A"} and \
                terms[0][0].split("[")[1] == terms[1][0].split("[")[1] and terms[0][1] * terms[1][1] > 0:
            cell = terms[0][0].split("[")[1].rstrip("]")
            entry["determined"] = f"D[{cell}] - A[{cell}]"
        nulls.append(entry)
    rank = int(np.sum(~null))
    report = {
        "n_parameters": len(names),
        "structural_zeros": "B and Gamma columns j >= n (over-actuated) have no effect and are fixed at 0"
        if rec.n_inputs > rec.n_outputs else "none",
        "rank": rank,
        "n_excited": len(live),
        "condition": float(rel[-1] ** -1) if rel[-1] > 0 else float("inf"),
        "not_excited": unexcited,
        "undetermined": nulls,
        "threshold": NULL_RTOL,
    }
    # standard errors: cov = sigma^2 (J^T J)^+ on the determined subspace (white residuals assumed)
    r = problem.residual(theta)
    # the weights make the fit stand for every sample: n_data residuals (white noise assumed)
    dof = max(n_data - rank - (len(problem.data) * lay.n if problem.offsets else 0) - lay.n * lay.n_states, 1)
    sigma2 = float(r @ r) / dof
    se: dict[str, list[list[float | None]]] = {f: [[None] * lay.k for _ in range(lay.n)] for f in _FIELDS}
    keep = ~null
    Vd = Vt[keep]
    cov_n = (Vd.T / s[keep] ** 2) @ Vd * sigma2  # in column-normalised coordinates
    std = np.sqrt(np.maximum(np.diag(cov_n), 0.0)) / norms[live]
    undetermined = np.sum(Vt[null] ** 2, axis=0) > 1e-6 if null.any() else np.zeros(len(live), dtype=bool)
    f, i, j = lay.cells
    for q, c in enumerate(live):
        if not undetermined[q]:
            se[_FIELDS[f[c]]][i[c]][j[c]] = float(std[q])
    # how D_jj and A_jj trade off: near +-1, one amplitude cannot tell a saturating loop from a huge linear state
    corr: dict[str, float] = {}
    where = {names[c]: q for q, c in enumerate(live)}
    for c in range(min(lay.n, lay.k)):
        a, b = where.get(f"D[{rec.outputs[c]},{rec.inputs[c]}]"), where.get(f"A[{rec.outputs[c]},{rec.inputs[c]}]")
        if a is not None and b is not None and cov_n[a, a] > 0 and cov_n[b, b] > 0:
            corr[f"{rec.outputs[c]}<-{rec.inputs[c]}"] = float(cov_n[a, b] / np.sqrt(cov_n[a, a] * cov_n[b, b]))
    errors = {"standard_errors": se, "correlation_D_A": corr,
              "residual_rms_of_range": float(np.sqrt(sigma2)), "samples": int(n_data),
              "note": "from the Jacobian at the optimum of the fit (decimated samples weighted to stand for every "
                      "sample), white residuals assumed: a lower bound when residuals are correlated; null where the "
                      "data leave the entry open"}
    return report, errors


# --------------------------------------------------------------------------
# fit quality
# --------------------------------------------------------------------------


def share_pct(share: float) -> str:
    """A share as a percentage for a message, rounded down to 0.01 % (a share below a threshold never reads as it).

    Parameters
    ----------
    share : float
        The share, 1 for all.

    Returns
    -------
    str
        E.g. ``"98.99"`` for 0.98999.
    """
    return f"{np.floor(round(10_000 * share, 6)) / 100:.2f}"  # the round: 0.57 is 5699.999... hundredths of a %


def fit_quality(params: BoucWenParams, rec: Recording, *, offsets: bool = True,
                experiments: Sequence[str] | None = None,
                initial_states: dict[str, Sequence[float]] | None = None) -> dict[str, Any]:
    """RMS error of the model on every experiment and on every transfer.

    Per experiment and output: RMS in µm, in % of that output's range in
    that experiment, and the fraction of the output's variance the model
    explains.  Per transfer (output i, input j) from the experiments that
    move U_j alone: pooled RMS in µm, in % of the output's range, and the
    variance explained.  Per output over every experiment used, whatever
    inputs it moves: the variance explained, ``1 - sum of squared residuals
    / sum over experiments of (samples x output variance)``.
    ``direct_transfers`` names the direct transfers (output i with input i,
    by index: the names may differ).  ``warnings`` flags each output the
    static model explains poorly (less than :data:`EXPLAINED_WARN`), with
    its figure.

    Parameters
    ----------
    params : BoucWenParams
        The model, inputs in V and outputs in µm.
    rec : Recording
        The experiments to compare it with.
    offsets : bool, optional
        Remove the mean residual of each experiment and output (a sensor
        offset) before the RMS; it is reported as ``offset_um``.
    experiments : sequence of str, optional
        Names of the experiments to use (default all).
    initial_states : dict, optional
        Per experiment name, the state h at its first sample, µm (n values);
        zero for the others.

    Returns
    -------
    dict
        ``transfers`` (``"<output><-<input>"`` -> ``rms_um``, ``range_um``,
        ``rms_pct``, ``explained``), ``direct_transfers``, ``experiments``
        (name -> output -> ``rms_um``, ``range_um``, ``rms_pct``,
        ``explained``, ``offset_um``), ``outputs`` (output -> ``explained``
        over every experiment used, None for an output that never moves),
        ``offsets_removed``, ``worst_transfer_rms_pct`` (None without a
        one-input experiment) and ``warnings``.

    Raises
    ------
    InputError
        Inputs the model cannot take (see :func:`mbwpipe.model.simulate`).
    """
    per_exp: dict[str, Any] = {}
    transfers: dict[str, dict[str, list[float]]] = {}
    pooled_sq = np.zeros(rec.n_outputs)  # per output over every experiment: squared residuals, µm^2
    pooled_ss = np.zeros(rec.n_outputs)  # and samples x output variance, µm^2
    states = initial_states or {}
    exps = [e for e in rec.experiments if experiments is None or e.name in experiments]
    with ThreadPoolExecutor(max_workers=_threads.workers(len(exps))) as pool:  # the kernels release the GIL
        models = list(pool.map(lambda e: simulate(params, e.U, h0=states.get(e.name)), exps))
    for e, Ym in zip(exps, models):
        r = e.Y - Ym
        off = r.mean(axis=0) if offsets else np.zeros(r.shape[1])
        r = r - off
        rng = column_ranges(e.Y)
        var = np.array([np.var(e.Y[:, i]) for i in range(e.Y.shape[1])])
        sq = np.einsum("ij,ij->j", r, r)
        pooled_sq += sq
        pooled_ss += var * r.shape[0]
        rms = np.sqrt(sq / r.shape[0])
        per_exp[e.name] = {
            out: {"rms_um": float(rms[i]), "range_um": float(rng[i]),
                  "rms_pct": float(100 * rms[i] / rng[i]) if rng[i] > 0 else None,
                  "explained": float(1.0 - rms[i] ** 2 / var[i]) if var[i] > 0 else None,
                  "offset_um": float(off[i])}
            for i, out in enumerate(rec.outputs)
        }
        moved = rec.moved_inputs(e)
        if len(moved) == 1:
            for i, out in enumerate(rec.outputs):
                t = transfers.setdefault(f"{out}<-{moved[0]}", {"sq": [], "n": [], "range": [], "ss": []})
                t["sq"].append(float(np.sum(r[:, i] ** 2)))
                t["n"].append(float(r.shape[0]))
                t["range"].append(float(rng[i]))
                t["ss"].append(float(var[i] * r.shape[0]))
    tr: dict[str, dict[str, Any]] = {}
    for key, t in transfers.items():
        rms = float(np.sqrt(sum(t["sq"]) / sum(t["n"])))
        span = max(t["range"])
        ss = sum(t["ss"])
        tr[key] = {"rms_um": rms, "range_um": span, "rms_pct": float(100 * rms / span) if span > 0 else None,
                   "explained": float(1.0 - sum(t["sq"]) / ss) if ss > 0 else None}
    worst = max((v["rms_pct"] for v in tr.values() if v["rms_pct"] is not None), default=None)
    outputs = {out: {"explained": float(1.0 - pooled_sq[i] / pooled_ss[i]) if pooled_ss[i] > 0 else None}
               for i, out in enumerate(rec.outputs)}
    warnings = []
    direct = [f"{params.outputs[c]}<-{params.inputs[c]}" for c in range(min(params.shape))]  # paired by index
    for out, v in outputs.items():
        if v["explained"] is not None and v["explained"] < EXPLAINED_WARN:
            warnings.append(f"{out}: the static hysteresis model explains only {share_pct(v['explained'])} % of the "
                            f"output variance over the {len(exps)} experiment(s) of the fit: the model class may be "
                            "wrong (dynamics, creep?); run mbwpipe diagnose")
    return {"transfers": tr, "direct_transfers": direct, "experiments": per_exp, "outputs": outputs,
            "offsets_removed": offsets, "worst_transfer_rms_pct": worst,
            "warnings": warnings}


# --------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------


def _stage_count(data: Sequence[_Data], rec: Recording, opts: IdentifyOptions) -> int:
    """The fit stages :func:`identify` will announce: per input moved alone its direct transfer (Eq. 10, for
    an input with a fed-back state) and its couplings (Eq. 13); the joint refinement where it runs; the
    identifiability analysis."""
    m = min(rec.n_outputs, rec.n_inputs)
    alone = {j for j in range(rec.n_inputs) if any(d.excited == (j,) for d in data)}
    staged = sum(2 if j < m else 1 for j in alone)
    has_multi = any(len(d.excited) > 1 for d in data)
    joint = opts.method == "joint" or (opts.method == "auto" and (has_multi or alone != set(range(rec.n_inputs))))
    return staged + int(joint) + 1


@_threads.one_blas_thread
def identify(rec: Recording, options: IdentifyOptions | None = None, *,
             progress: Progress | None = None) -> IdentifyResult:
    """Identify the multivariable Bouc-Wen model of ``rec`` (paper Sec. IV).

    Parameters
    ----------
    rec : Recording
        Experiments with inputs in V and outputs in µm (any other consistent
        units work the same: the fit runs in normalised coordinates).
    options : IdentifyOptions, optional
    progress : Progress, optional
        Called with the name of each fit stage as it starts, and the stages done of all
        (:class:`mbwpipe._progress.Progress`).

    Notes
    -----
    ``initial_state="auto"`` on a lab recording fits it twice, with the
    history ``rest`` and with a free initial state per record (``fit``), and
    keeps ``rest`` unless the records reject it.  A free state is the safe
    hypothesis about an unknown history, but it is not free: on a record of
    one amplitude at one rate, the transient from the record's start is the
    only information on how fast the loop saturates; a free state absorbs it,
    and with it any misfit of the model class (creep, dynamics), and leaves
    D and A on a ridge that predicts other amplitudes badly (the measured
    P-885 record: correlation 1.0000, the held-out error doubled).  ``rest``
    (h = 0 at 0 V, the first command reached by a jump; the same as ``zero``
    when the first command is 0 V) uses that transient.  The records reject
    it when its fit ends in a degenerate corner (a state at 0 V that is not
    zero, such as a remanent state after an earlier drive) or when its
    residual energy is more than :data:`REST_REJECT_RATIO` times the free
    state's (a start away from rest leaves a misfit that a free state
    removes; creep or a sensor delay that a free state merely absorbs at the
    start costs ``rest`` much less).
    The decision is made on the training records alone and is recorded in
    the data stage of ``stages`` (``initial_state_choice``).

    Raises
    ------
    IdentificationError
        When the data cannot pose the problem or every fit ends outside the
        admissible class.
    """
    opts = options or IdentifyOptions()
    if opts.structure == "static":
        return _identify_static(rec, opts, progress)
    t0 = time.perf_counter()
    budget = opts.max_seconds if opts.max_seconds is not None else DYNAMIC_SECONDS
    periodic = _periodic_records(rec, opts)
    if opts.structure in ("cascade", "feedback"):
        return _identify_dynamic(rec, periodic, (opts.structure,), t0 + budget, progress, None, opts)
    if not periodic:
        return _identify_static(rec, opts, progress)
    check = replace(opts, max_seconds=STATIC_CHECK_SHARE * budget)
    try:
        static: IdentifyResult | IdentificationError = _identify_static(rec, check, progress)
    except IdentificationError as exc:
        static = exc
    if isinstance(static, IdentifyResult):
        low = {o: v for o, v in static.explained.items() if v is not None and v < STATIC_ENOUGH}
        if not low:
            return static
        why = ("the static model explains " + ", ".join(f"{o} {share_pct(v)} %" for o, v in low.items())
               + f" of the variance (less than {100 * STATIC_ENOUGH:g} %)")
    else:
        why = f"no static model ({static})"
    return _identify_dynamic(rec, periodic, ("cascade", "feedback"), t0 + budget, progress, why, opts)


def _identify_static(rec: Recording, opts: IdentifyOptions, progress: Progress | None) -> IdentifyResult:
    """:func:`identify` of the static model (the paper's)."""
    t0 = time.perf_counter()
    deadline = None if opts.max_seconds is None else t0 + opts.max_seconds
    if opts.initial_state != "auto" or rec.source != "lab":
        state = opts.initial_state if opts.initial_state != "auto" else "zero"
        data = _prepare(rec, replace(opts, initial_state=state))
        return _identify_from(rec, opts, state, data, deadline, counted(progress, _stage_count(data[0], rec, opts)))
    return _identify_lab(rec, opts, deadline, progress)


def _identify_lab(rec: Recording, opts: IdentifyOptions, deadline: float | None,
                  progress: Progress | None) -> IdentifyResult:
    """``initial_state="auto"`` on lab records: the history ``rest`` unless the records reject it (:data:`REST_REJECT_RATIO`).

    A free initial state per record (``fit``) is the safe hypothesis about an
    unknown history, but it is not free: on a record of one amplitude at one
    rate the transient from the record's start is the only information on
    how fast the loop saturates, and a free state absorbs it (and any misfit
    of the model class: creep, dynamics), leaving D and A on a ridge that
    predicts other amplitudes badly.  A record that starts from rest at
    0 V (``rest``, the same as ``zero`` for a record whose first command is
    0 V) carries that information in its start.  So both are fitted on the
    training records and ``rest`` is kept unless the records reject it: its
    fit ends in a degenerate corner (a state at 0 V that is not zero, e.g.
    a remanent state after an earlier drive), or its residual energy is
    more than :data:`REST_REJECT_RATIO` times the free state's (a start away
    from rest, which a wrong history shows as a misfit a free state
    removes).  The choice, both fits' residual energies and any refusal are
    in the data stage of ``stages`` (``initial_state_choice``).
    """
    rest_data = _prepare(rec, replace(opts, initial_state="rest"))
    fit_data = _prepare(rec, replace(opts, initial_state="fit"))
    say = counted(progress, _stage_count(rest_data[0], rec, opts) + _stage_count(fit_data[0], rec, opts))
    results: dict[str, IdentifyResult] = {}
    refused: dict[str, IdentificationError] = {}
    for state, data in (("fit", fit_data), ("rest", rest_data)):
        try:
            results[state] = _identify_from(rec, opts, state, data, deadline, say)
        except IdentificationError as exc:
            refused[state] = exc
    if not results:
        raise refused["fit"]
    energy = {state: _residual_energy(res, rec) for state, res in results.items()}
    if "rest" not in results:
        chosen, why = "fit", "rest refused: " + str(refused["rest"])
    elif "fit" not in results:
        chosen, why = "rest", "fit refused: " + str(refused["fit"])
    elif energy["rest"] > REST_REJECT_RATIO * energy["fit"]:
        chosen, why = "fit", (f"rest rejected: its residual energy is {energy['rest'] / energy['fit']:.4g} times the "
                              f"free state's (more than {REST_REJECT_RATIO:g})")
    else:
        chosen, why = "rest", (f"rest kept: its residual energy is {energy['rest'] / energy['fit']:.4g} times the "
                               f"free state's (at most {REST_REJECT_RATIO:g})")
    res = results[chosen]
    res.stages[0]["initial_state_choice"] = {"chosen": chosen, "reason": why,
                                             "residual_energy": {k: energy[k] for k in sorted(energy)}}
    return res


def _residual_energy(res: IdentifyResult, rec: Recording) -> float:
    """Sum over the experiments and outputs of a fit report of (samples x RMS^2 / output range^2): the cost fitted."""
    total = 0.0
    for name, outs in res.fit["experiments"].items():
        n = len(rec.experiment(name).t)
        total += sum(n * (v["rms_um"] / v["range_um"]) ** 2 for v in outs.values() if v["range_um"] > 0)
    return total


def _identify_from(rec: Recording, opts: IdentifyOptions, state: str,
                   prepared: tuple[list[_Data], _Units, float, float, list[str]], deadline: float | None,
                   say: Callable[[str], None]) -> IdentifyResult:
    """:func:`identify` with the initial state ``state`` (zero, rest or fit) on the data ``prepared``."""
    data, units, step, share, moving = prepared
    fit_h0 = state == "fit"
    rest = state == "rest"
    stages: list[dict[str, Any]] = [{"stage": "data", "normalisation": {
        "input_ranges_v": units.u.tolist(), "output_ranges_um": units.y.tolist()},
        "path_step_of_range": step, "fit_samples": int(sum(d.U.shape[0] for d in data)),
        "fit_share_of_each_record": share,
        "initial_state": "fitted per experiment" if fit_h0 else ("rest: h = 0 at 0 V before each record" if rest
                                                                 else "zero at each record's first sample")}]
    has_single = any(len(d.excited) == 1 for d in data)
    has_multi = any(len(d.excited) > 1 for d in data)
    if opts.method == "staged" and not has_single:
        raise IdentificationError("the staged procedure needs experiments that move one input at a time; none found")
    n, k = rec.n_outputs, rec.n_inputs
    covered: set[int] = set()
    states: dict[str, FloatArray] = {}
    if has_single:
        params_n, covered, states = _staged(data, rec, opts, fit_h0, deadline, stages, say)
    all_inputs = set(range(k))
    joint = opts.method == "joint" or (opts.method == "auto" and (has_multi or covered != all_inputs))
    fit_data = _fit_set(data) if joint else _fit_set([d for d in data if len(d.excited) == 1])
    if joint:
        say("joint refinement of all parameters")
        if has_single:
            starts = [("staged", params_n)]
        else:
            starts = [("linear", _linear_start(fit_data, rec))]
            ee = _equation_error_mimo(fit_data, rec)
            if ee is not None:
                starts.insert(0, ("equation error", ee))
        params_n, states, problem, theta, jac = _fit_joint(starts, fit_data, opts, states if fit_h0 else None,
                                                      deadline, stages)
    else:
        layout = _Layout.full(n, k, len(fit_data) if fit_h0 else 0)
        problem = _Problem(layout, params_n, fit_data, opts.offsets)
        theta = layout.pack(params_n, np.array([states.get(d.name, np.zeros(n)) for d in fit_data])
                            if fit_h0 else None)
        jac = None
    method = "staged+joint" if (has_single and joint) else ("joint" if joint else "staged")
    say("identifiability and standard errors")
    ident, errors = _identifiability(problem, theta, units, rec,
                                     int(round(sum(float(d.w @ d.w) * d.Y.shape[1] for d in fit_data))), jac)
    ident["method"] = method
    ident["split_convention"] = SPLIT_CONVENTION if not joint or any(
        "determined" in u for u in ident["undetermined"]) else "not needed: the data determine every split"
    params = units.to_model(params_n)
    h0_um = {name: (np.asarray(v) * units.y).tolist() for name, v in states.items()} if fit_h0 else {}
    if rest:  # the state after the jump from 0 V to each record's first command
        h0_um = {e.name: simulate_state(params, np.vstack([np.zeros((1, k)), e.U[:1]]))[-1].tolist()
                 for e in rec.experiments if e.name in moving}
    fit = fit_quality(params, rec, offsets=opts.offsets, experiments=moving,
                      initial_states=h0_um)
    explained = {out: v["explained"] for out, v in fit.pop("outputs").items()}
    fit["parameter_errors"] = errors
    if any("time limit" in str(st.get("message", "")) for st in stages):
        fit["warnings"].append(f"stopped at the time limit of {opts.max_seconds:g} s: the fits did not all converge; "
                               "the parameters are the best found so far")
    for key, r in errors["correlation_D_A"].items():
        if abs(r) > RIDGE_CORRELATION:
            fit["warnings"].append(
                f"{key}: D and A trade off (correlation {r:.4f}): the records do not determine how the loop "
                "saturates (B); excite several amplitudes, or if the records start from rest try initial_state='rest'")
    if h0_um:
        fit["initial_states_um"] = h0_um
    return IdentifyResult(params=params, fit=fit, identifiability=ident, stages=stages, initial_states=h0_um,
                          explained=explained)


def parameter_file(result: IdentifyResult, rec: Recording, options: IdentifyOptions, *,
                   recording_file: str | os.PathLike[str]) -> ParamsFile:
    """The identified model with its fit report and provenance, as a parameter file (``mbwpipe.params``).

    Parameters
    ----------
    result : IdentifyResult
        The result of :func:`identify`.
    rec : Recording
        The recording it was identified on (after any selection of inputs and outputs).
    options : IdentifyOptions
        The options it was identified with.
    recording_file : path-like
        The recording's file, named and hashed in the provenance.

    Returns
    -------
    ParamsFile
    """
    from ._version import __version__
    from ._io import sha256_file

    path = Path(recording_file)
    provenance: dict[str, Any] = {
        "stage": "identify",
        "mbwpipe_version": __version__,
        "recording": path.name,
        "recording_sha256": sha256_file(path),
        "recording_source": rec.source,
        "experiments_used": sorted({e for s in result.stages for e in s.get("experiments", [])}),
        "options": {"method": options.method, "experiments": options.experiments, "inputs": rec.inputs,
                    "outputs": rec.outputs, "decimate": options.decimate, "offsets": options.offsets,
                    "initial_state": options.initial_state, "max_nfev": options.max_nfev,
                    "max_seconds": options.max_seconds, "solver": options.solver},
        "stages": result.stages,
    }
    if result.dynamics is not None:
        provenance["options"] |= {"structure": options.structure, "order": options.order}
    return ParamsFile(result.params, fit=result.fit, identifiability=result.identifiability, provenance=provenance,
                      dynamics=result.dynamics)


def _periodic_records(rec: Recording, opts: IdentifyOptions) -> list[Any]:
    """The experiments of periodic input with at least two periods, as :class:`mbwpipe._dynfit.Periodic`, their
    leading transient periods dropped (:func:`mbwpipe._dynfit.periodic_experiments`)."""
    from ._dynfit import periodic_experiments

    return periodic_experiments(rec.experiments, opts.experiments or None)


def dynamic_fit_report(model: DynamicModel, rec: Recording, names: Sequence[str]) -> dict[str, Any]:
    """RMS error of a dynamic model on periodic experiments: each from its periodic steady state.

    Per experiment and output: RMS in µm, in % of the output's range, the variance explained; per output over
    the experiments, the variance explained; ``warnings`` for outputs below :data:`EXPLAINED_WARN`.

    Parameters
    ----------
    model : DynamicModel
    rec : Recording
    names : sequence of str
        Periodic experiments.

    Returns
    -------
    dict
        ``experiments``, ``outputs``, ``warnings`` (as :func:`fit_quality`), ``initial_state``.
    """
    per_exp: dict[str, Any] = {}
    ss = np.zeros(rec.n_outputs)
    var = np.zeros(rec.n_outputs)
    for name in names:
        e = rec.experiment(name)
        P = e.period_samples
        Y = simulate_dynamic(model, e.U, state=periodic_state(model, e.U[:P]))
        r = e.Y - Y
        rng = np.ptp(e.Y, axis=0)
        v = np.var(e.Y, axis=0)
        per_exp[name] = {o: {"rms_um": float(np.sqrt(np.mean(r[:, i] ** 2))), "range_um": float(rng[i]),
                             "rms_pct": float(100 * np.sqrt(np.mean(r[:, i] ** 2)) / rng[i]) if rng[i] > 0 else None,
                             "explained": float(1 - np.mean(r[:, i] ** 2) / v[i]) if v[i] > 0 else None}
                         for i, o in enumerate(rec.outputs)}
        ss += np.sum(r ** 2, axis=0)
        var += len(e.t) * v
    outputs = {o: (float(1 - ss[i] / var[i]) if var[i] > 0 else None) for i, o in enumerate(rec.outputs)}
    warnings = [f"output {o}: the {model.structure} model explains {share_pct(v)} % of its variance"
                for o, v in outputs.items() if v is not None and v < EXPLAINED_WARN]
    return {"experiments": per_exp, "outputs": outputs, "warnings": warnings,
            "initial_state": "periodic steady state of each experiment's first period"}


def _identify_dynamic(rec: Recording, records: Sequence[Any], structures: Sequence[str], deadline: float,
                      progress: Progress | None, why: str | None, opts: IdentifyOptions) -> IdentifyResult:
    """:func:`identify` of the dynamic structures (:func:`mbwpipe._dynfit.identify_dynamic`) on the periodic
    experiments ``records`` (:func:`_periodic_records`); ``why`` says why ``auto`` came here."""
    from ._dynfit import identify_dynamic, sample_rate_hz

    if not records:
        raise IdentificationError("the dynamic structures are identified from periodic multisines, and no experiment "
                                  "has a period of at least two repetitions (ingest --period N, or a periodic suite)")
    names = [r.name for r in records]
    try:
        fs = sample_rate_hz([rec.experiment(name) for name in names])
    except InputError as exc:
        raise IdentificationError(str(exc)) from None
    say = (lambda line: progress(line)) if progress is not None else None
    if say is not None and why is not None:
        say(f"{why}: the dynamic structures")
    mono_deadline = time.monotonic() + max(1.0, deadline - time.perf_counter())
    try:
        fit = identify_dynamic(records, inputs=rec.inputs, outputs=rec.outputs, fs_hz=fs, structures=structures,
                               order=opts.order, deadline=mono_deadline, progress=say)
    except InputError as exc:
        raise IdentificationError(f"the dynamic structures could not be identified: {exc}") from None
    report = dynamic_fit_report(fit.model, rec, names)
    warnings = list(report["warnings"])
    if fit.stopped_short:
        warnings.append(f"stopped short: {fit.stopped_short}; raise --max-seconds for the whole identification")
    report["warnings"] = warnings
    stages: list[dict[str, Any]] = [{"stage": "structure", "chosen": fit.structure, "order": fit.order,
                                     "why": why or f"--structure {opts.structure}", "experiments": names,
                                     "validation_um": fit.validation_um, "orders_um": fit.orders_um}]
    stages += fit.stages
    ident = {"method": f"{fit.structure} dynamics, order {fit.order}", "structure": fit.structure,
             "order": fit.order, "sample_rate_hz": fs, "rank": None, "n_parameters": None}
    return IdentifyResult(params=fit.model.hysteresis, fit=report, identifiability=ident, stages=stages,
                          explained=report["outputs"], dynamics=fit.model)
