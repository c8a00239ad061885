"""The multivariable Bouc-Wen hysteresis model (paper Sec. III, Eq. 4-5).

::

    y = D U - h                                                     (Eq. 4)
    dh/dt = A dU/dt - B (|dU/dt| o h^) - Gamma (dU/dt o |h^|)

with D, A, B, Gamma in R^{n x k} for k inputs (V) and n outputs (µm);
D and A in µm/V, B and Gamma in 1/V.  ``h^`` is the state truncated or
zero-padded to length k (Sec. III), see :mod:`mbwpipe._kernels` for the
reading taken where the paper is inconsistent (Eq. 7 vs Eq. 4, Eq. 23).

Array convention, everywhere in mbwpipe: time on axis 0, channels on axis 1,
``U`` of shape (N, k) in V, ``Y`` and ``H`` of shape (N, n) in µm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._kernels import EPS_SUBSTEP, MAX_DIM, MAX_SUBSTEPS, count_steps, path_kernel
from .errors import InputError

FloatArray = NDArray[np.float64]


def _matrix(name: str, value: ArrayLike) -> FloatArray:
    arr = np.array(value, dtype=np.float64)
    if arr.ndim != 2:
        raise InputError(f"{name} must be a 2-D matrix (n outputs x k inputs), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} has non-finite entries")
    arr.setflags(write=False)
    return arr


def channel_names(inputs: Any, outputs: Any, k: int, n: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The names of a model's k inputs and n outputs: as given, or ``u1..uk`` and ``y1..yn`` when empty.

    Parameters
    ----------
    inputs, outputs : sequence of str
        The names given (empty: the defaults).
    k, n : int
        Numbers of inputs and outputs.

    Returns
    -------
    tuple of str, tuple of str

    Raises
    ------
    InputError
        Names that are not k (n) distinct strings.
    """
    ins = tuple(inputs) or tuple(f"u{j + 1}" for j in range(k))
    outs = tuple(outputs) or tuple(f"y{i + 1}" for i in range(n))
    if len(ins) != k or len(set(ins)) != k:
        raise InputError(f"need {k} distinct input names, got {list(ins)}")
    if len(outs) != n or len(set(outs)) != n:
        raise InputError(f"need {n} distinct output names, got {list(outs)}")
    return ins, outs


@dataclass(frozen=True, eq=False)
class BoucWenParams:
    """Parameters of the multivariable Bouc-Wen model (Eq. 4).

    Parameters
    ----------
    D, A : array_like, shape (n, k)
        Piezoelectric gains and hysteresis input gains, µm/V.
    B, Gamma : array_like, shape (n, k)
        Hysteresis shape parameters, 1/V.
    inputs, outputs : tuple of str, optional
        Names of the k inputs and n outputs (e.g. ``("x", "y", "z")``);
        default ``u1..uk`` and ``y1..yn``.

    Raises
    ------
    InputError
        A matrix that is not 2-D or has non-finite entries, matrices of
        different shapes, more than ``MAX_DIM`` (12) inputs or outputs, or
        names that are not k (n) distinct strings.

    Notes
    -----
    The arrays are stored read-only; use :meth:`replace` to derive a copy.
    Columns j >= n of B and Gamma (over-actuated systems) multiply the
    zero-padded part of ``h^`` and therefore have no effect.
    """

    D: FloatArray
    A: FloatArray
    B: FloatArray
    Gamma: FloatArray
    inputs: tuple[str, ...] = field(default=())
    outputs: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        mats = {name: _matrix(name, getattr(self, name)) for name in ("D", "A", "B", "Gamma")}
        shape = mats["D"].shape
        for name, arr in mats.items():
            if arr.shape != shape:
                raise InputError(f"{name} has shape {arr.shape}, D has {shape}: all four must be n x k")
            object.__setattr__(self, name, arr)
        n, k = shape
        if not (1 <= n <= MAX_DIM and 1 <= k <= MAX_DIM):
            raise InputError(f"a model of {n} outputs x {k} inputs: this version supports 1 to {MAX_DIM} of each")
        inputs, outputs = channel_names(self.inputs, self.outputs, k, n)
        object.__setattr__(self, "inputs", inputs)
        object.__setattr__(self, "outputs", outputs)

    @classmethod
    def from_mapping(cls, m: Any, *, inputs: Any, outputs: Any) -> BoucWenParams:
        """Parameters from a mapping with keys ``D``, ``A``, ``B``, ``Gamma`` (a parsed file).

        Parameters
        ----------
        m : mapping
            ``D``, ``A`` (µm/V), ``B``, ``Gamma`` (1/V) as n x k nested lists
            or arrays; other keys are ignored.
        inputs, outputs : sequence of str
            Names of the k inputs and n outputs.

        Returns
        -------
        BoucWenParams

        Raises
        ------
        KeyError
            One of the four matrices is missing.
        InputError
            As for :class:`BoucWenParams`.
        """
        return cls(D=m["D"], A=m["A"], B=m["B"], Gamma=m["Gamma"], inputs=tuple(inputs), outputs=tuple(outputs))

    @property
    def n_outputs(self) -> int:
        """Number of outputs n."""
        return int(self.D.shape[0])

    @property
    def n_inputs(self) -> int:
        """Number of inputs k."""
        return int(self.D.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        """(n outputs, k inputs)."""
        return (self.n_outputs, self.n_inputs)

    def replace(self, **changes: object) -> BoucWenParams:
        """A copy with some fields changed (validated again).

        Parameters
        ----------
        **changes
            New values of fields (``D``, ``A``, ``B``, ``Gamma``, ``inputs``,
            ``outputs``), by name.

        Returns
        -------
        BoucWenParams

        Raises
        ------
        InputError
            As for :class:`BoucWenParams`.
        """
        return replace(self, **changes)  # type: ignore[arg-type]

    def as_dict(self) -> dict[str, object]:
        """The model as plain JSON-serialisable data.

        Returns
        -------
        dict
            ``inputs`` and ``outputs`` (lists of names) and ``D``, ``A``,
            ``B``, ``Gamma`` (n x k nested lists).
        """
        return {
            "inputs": list(self.inputs),
            "outputs": list(self.outputs),
            "D": self.D.tolist(),
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "Gamma": self.Gamma.tolist(),
        }

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BoucWenParams):
            return NotImplemented
        return (
            self.inputs == other.inputs
            and self.outputs == other.outputs
            and all(np.array_equal(getattr(self, f), getattr(other, f)) for f in ("D", "A", "B", "Gamma"))
        )

    __hash__ = None  # type: ignore[assignment]


def change_units(params: BoucWenParams, *, input_scale: ArrayLike, output_scale: ArrayLike) -> BoucWenParams:
    """The same device in other units: inputs ``U' = U / input_scale``, outputs ``Y' = Y / output_scale``.

    Parameters
    ----------
    params : BoucWenParams
        The model in the present units (U in V, Y in µm).
    input_scale : array_like, shape (k,)
        Per input, how many present input units one new unit is (e.g. 100 for
        a new unit of 100 V).
    output_scale : array_like, shape (n,)
        Per output, the same for the outputs and the state h.

    Returns
    -------
    BoucWenParams
        ``D'_ij = D_ij c_j / s_i`` and ``A'_ij = A_ij c_j / s_i`` (Eq. 4: y_i
        and h_i scale by 1/s_i, U_j by 1/c_j), ``B'_ij = B_ij c_j s_j / s_i``
        and ``Gamma'`` likewise (they multiply dU_j and the state h^_j, whose
        unit is that of output j; the padded columns j >= n stay as they are).
        The new model's output on ``U / c`` is exactly ``Y / s``.

    Raises
    ------
    InputError
        A scale that is not finite and positive.
    """
    n, k = params.shape
    c = np.broadcast_to(np.asarray(input_scale, dtype=np.float64), (k,))
    s = np.broadcast_to(np.asarray(output_scale, dtype=np.float64), (n,))
    if not (np.all(np.isfinite(c)) and np.all(c > 0) and np.all(np.isfinite(s)) and np.all(s > 0)):
        raise InputError("unit scales must be finite and positive")
    gain = c[None, :] / s[:, None]
    state = np.ones(k)
    state[: min(n, k)] = s[: min(n, k)]
    shape = gain * state[None, :]
    return params.replace(D=params.D * gain, A=params.A * gain, B=params.B * shape, Gamma=params.Gamma * shape)


def _as_inputs(params: BoucWenParams, U: ArrayLike) -> FloatArray:
    arr = np.ascontiguousarray(U, dtype=np.float64)
    if arr.ndim == 1 and params.n_inputs == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != params.n_inputs:
        raise InputError(f"U must have shape (N, {params.n_inputs}) in V, got {arr.shape}")
    if arr.shape[0] < 1:
        raise InputError("U has no samples")
    return arr


def _initial_state(params: BoucWenParams, h0: ArrayLike | None) -> FloatArray:
    n = params.n_outputs
    h_init = np.zeros(n) if h0 is None else np.asarray(h0, dtype=np.float64).reshape(-1)
    if h_init.shape != (n,) or not np.all(np.isfinite(h_init)):
        raise InputError(f"h0 must be {n} finite values in µm")
    return h_init


def _output(params: BoucWenParams, U: FloatArray, out: np.ndarray | None) -> FloatArray:
    shape = (U.shape[0], params.n_outputs)
    if out is None:
        return np.empty(shape)
    if out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous or not out.flags.writeable:
        raise InputError(f"out must be a writable C-contiguous float64 array of shape {shape}")
    return out


def _run(params: BoucWenParams, U: FloatArray, h0: FloatArray, H: FloatArray, out: np.ndarray | None = None) -> FloatArray:
    Y = _output(params, U, out)
    status = path_kernel(params.n_outputs, params.n_inputs)(params.D, params.A, params.B, params.Gamma, U, h0, H, Y)
    if status == 1 or not np.all(np.isfinite(U[0])):
        raise InputError("U has non-finite samples")
    if status == 2:
        raise InputError(f"U has a step too large to integrate (|B|+|Gamma| times the step above "
                         f"{EPS_SUBSTEP * MAX_SUBSTEPS:g}: megavolts in one sample)")
    return Y


def simulate_state(params: BoucWenParams, U: ArrayLike, *, h0: ArrayLike | None = None) -> FloatArray:
    """Hysteresis state ``h`` (N, n) in µm along the input path ``U`` (N, k) in V (Eq. 4).

    The state starts at ``h0`` (default zero: a depoled actuator at the first
    sample) and moves on straight lines between samples; the result depends
    on the path only, not on its timing (see :mod:`mbwpipe._kernels`).

    Parameters
    ----------
    params : BoucWenParams
        The model.
    U : array_like, shape (N, k)
        Input voltages, V; shape (N,) is accepted when k = 1.
    h0 : array_like, shape (n,), optional
        State at the first sample, µm (default zero).

    Returns
    -------
    ndarray, shape (N, n)
        The state after each sample, µm (``H[0] = h0``).

    Raises
    ------
    InputError
        ``U`` or ``h0`` of the wrong shape, no samples, non-finite values, or
        a step too large to integrate.
    """
    Ua = _as_inputs(params, U)
    H = np.empty((Ua.shape[0], params.n_outputs))
    _run(params, Ua, _initial_state(params, h0), H)
    return H


def free_entries(n: int, k: int) -> NDArray[np.bool_]:
    """Which entries of the stacked (D, A, B, Gamma), shape (4, n, k), are free model parameters.

    Columns j >= n of B and Gamma multiply the zero padding of h^ (paper Sec. III, over-actuated systems):
    they have no effect and are not parameters.

    Parameters
    ----------
    n, k : int
        Numbers of outputs and inputs.

    Returns
    -------
    ndarray of bool, shape (4, n, k)
    """
    mask = np.ones((4, n, k), dtype=bool)
    mask[2:, :, n:] = False
    return mask


def simulate(
    params: BoucWenParams, U: ArrayLike, *, h0: ArrayLike | None = None, out: np.ndarray | None = None
) -> FloatArray:
    """Model output ``Y = D U - h`` (N, n) in µm for inputs ``U`` (N, k) in V (Eq. 4).

    Parameters
    ----------
    params : BoucWenParams
        The model.
    U : array_like, shape (N, k)
        Input voltages, V; shape (N,) is accepted when k = 1.
    h0 : array_like, shape (n,), optional
        State at the first sample, µm (default zero).
    out : ndarray, shape (N, n), optional
        A writable C-contiguous float64 array to write the output into, e.g.
        to reuse one buffer for many paths; by default a new array.

    Returns
    -------
    ndarray, shape (N, n)
        The outputs, µm (``out`` itself when given).

    Raises
    ------
    InputError
        ``U``, ``h0`` or ``out`` of the wrong shape or kind, no samples,
        non-finite values, or a step too large to integrate.

    Examples
    --------
    >>> import numpy as np
    >>> from mbwpipe import BoucWenParams, simulate
    >>> p = BoucWenParams(D=[[0.17]], A=[[0.06]], B=[[0.007]], Gamma=[[0.0016]])
    >>> Y = simulate(p, np.linspace(0.0, 200.0, 101)[:, None])
    >>> Y.shape
    (101, 1)
    """
    Ua = _as_inputs(params, U)
    return _run(params, Ua, _initial_state(params, h0), np.empty((1, params.n_outputs)), out)


def integration_steps(params: BoucWenParams, U: ArrayLike, limit: float = math.inf) -> int:
    """The number of integration steps the kernel takes on ``U``: one per sample, more where a step is cut.

    A step whose bound ``eps = max_i sum_j (|B_ij| + |Gamma_ij|) |dU_j|`` (j over the fed-back states)
    exceeds ``EPS_SUBSTEP`` is cut into ``ceil(eps / EPS_SUBSTEP)`` equal sub-steps (``mbwpipe._kernels``);
    the cost of a simulation grows with this count.  A model whose hysteresis saturates within a volt
    (``B`` of tenths per volt: a fit that takes a phase lag for a loop) on fast samples needs hundreds of
    sub-steps per sample.

    Parameters
    ----------
    params : BoucWenParams
        The model.
    U : array_like, shape (N, k)
        Input voltages, V.
    limit : float, optional
        Stop counting as soon as the count exceeds it (a cheap test of a budget): the count returned is
        then larger than ``limit``, not the total.

    Returns
    -------
    int
        Steps, at least ``N - 1``; a non-finite or huge step counts ``MAX_SUBSTEPS``.
    """
    Ua = np.ascontiguousarray(U, dtype=np.float64)
    Ua = Ua.reshape(Ua.shape[0], -1)
    if Ua.shape[0] < 2:
        return 0
    return int(count_steps(_step_rates(params), Ua, float(limit)))


def _step_rates(params: BoucWenParams) -> FloatArray:
    """``|B| + |Gamma|`` over the fed-back columns (n, min(n, k)), 1/V: a step's ``eps`` per volt of each input."""
    m = min(params.n_outputs, params.n_inputs)
    return np.ascontiguousarray(np.abs(params.B[:, :m]) + np.abs(params.Gamma[:, :m]))


def steps_exceed(params: BoucWenParams, U: FloatArray, limit: float, *, variation: FloatArray | None = None) -> bool:
    """Whether the kernel needs more than ``limit`` integration steps on ``U`` (:func:`integration_steps`).

    Each sample takes ``max(1, ceil(eps / EPS_SUBSTEP))`` steps, at most ``1 + eps / EPS_SUBSTEP``, and
    ``eps <= sum_ij L_ij |dU_j|`` (``L`` = ``|B| + |Gamma|`` over the fed-back columns): over the path, at most
    ``N - 1 + sum_ij L_ij V_j / EPS_SUBSTEP`` with ``V_j`` input j's total variation.  Below ``limit`` (nearly
    always, for a budget of several steps per sample) the steps need no counting.

    Parameters
    ----------
    params : BoucWenParams
        The model.
    U : ndarray, shape (N, k)
        Input voltages, V.
    limit : float
        The budget of steps.
    variation : ndarray, shape (k,), optional
        ``sum_q |U[q] - U[q-1]|`` per input, V, when known (a path simulated many times).

    Returns
    -------
    bool
    """
    if variation is None:
        variation = np.sum(np.abs(np.diff(U, axis=0)), axis=0)
    L = _step_rates(params)
    bound = U.shape[0] + float(np.sum(L @ variation[:L.shape[1]])) / EPS_SUBSTEP * (1.0 + 1e-9)
    return not bound <= limit and integration_steps(params, U, limit=limit) > limit
