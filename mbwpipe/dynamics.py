"""Bouc-Wen hysteresis joined to MIMO linear dynamics: one linear fractional representation.

The paper's model (Eq. 4) is rate-independent.  A device driven at scan rates is dynamic: the hysteresis
of its piezo stacks drives (or sits inside) a structure with modes.  One discrete-time form, sample time
``Ts`` (s), holds the static model and both structures of the hysteresis and the dynamics::

    x[q+1] = A x[q] + B_u u[q] + B_w w[q]            linear dynamics, order m (states x)
    y[q]   = C x[q] + D_u u[q] + D_w w[q]            the device's n outputs, µm
    z[q]   = C_z x[q] + D_zu u[q]                    the hysteresis input (n_z channels)
    w[q]   = D_h z[q] - h[q]                         its output (n_w channels), Eq. 4 on the path of z:
    dh = A_h dz - B_h (|dz| o h^) - Gamma_h (dz o |h^|)

with ``u`` (k,) the inputs in V.  ``D_h, A_h, B_h, Gamma_h`` are an ordinary :class:`~mbwpipe.model.BoucWenParams`
of n_w outputs and n_z inputs (:attr:`DynamicModel.hysteresis`); ``h`` moves on straight lines of ``z``
between samples, as the static model's state does between input samples (:mod:`mbwpipe._kernels`).

- **static** (order 0): ``z = u``, ``y = w = D u - h``: the paper's model.
- **cascade** (``C_z = 0``, Hammerstein): the hysteresis is driven by the voltages, its output drives the
  dynamics, ``y = G(q) [D_h u - h(u)]`` (plus ``D_u u``).  A cascade scales the frequency response with the
  amplitude but cannot move a resonance.
- **feedback** (``C_z != 0``): the hysteresis is driven by the structure's states, as the Bouc-Wen oscillator
  of structural dynamics has it (the piezo's hysteretic stiffness inside the structure).  With
  ``D_h = A_h`` the hysteresis is silent for small motions (``h`` follows ``A_h z``) and softens the loop as
  the amplitude grows: resonances move down, the low-frequency gain rises.

There is no algebraic loop: ``z[q]`` depends on ``x[q]`` and ``u[q]`` only.  The unit of ``z`` is V for a
cascade; for feedback it is the unit the identification gave it (µm when ``z`` is the linear part's output);
``w`` is in the unit ``B_w`` and ``D_w`` take (V-equivalent when it acts as an extra input voltage).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from ._jit import _NJIT
from ._kernels import general_step
from .errors import InputError
from .model import BoucWenParams, _matrix, channel_names

FloatArray = NDArray[np.float64]

#: The structures, in the order of their complexity.
STRUCTURES = ("static", "cascade", "feedback")
#: The linear part's matrices and their shapes, in terms of (m states, k inputs, n outputs, n_z, n_w).
LINEAR_FIELDS = ("A", "B_u", "B_w", "C", "D_u", "D_w", "C_z", "D_zu")
#: The most states a model's linear dynamics may have.
MAX_ORDER = 400
#: The largest pole modulus a stored model may have: the dynamics must be (strictly) stable.
MAX_POLE_RADIUS = 1.0 - 1e-9


def _shapes(m: int, k: int, n: int, nz: int, nw: int) -> dict[str, tuple[int, int]]:
    return {"A": (m, m), "B_u": (m, k), "B_w": (m, nw), "C": (n, m), "D_u": (n, k), "D_w": (n, nw),
            "C_z": (nz, m), "D_zu": (nz, k)}


def _any_matrix(name: str, value: ArrayLike, shape: tuple[int, int]) -> FloatArray:
    arr = np.array(value, dtype=np.float64)
    if arr.size == 0:
        arr = arr.reshape(shape)
    arr = _matrix(name, arr) if arr.size else arr
    if arr.shape != shape:
        raise InputError(f"{name} has shape {arr.shape}, expected {shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class DynamicModel:
    """The hysteresis and the linear dynamics of a device (module docstring: the equations).

    Parameters
    ----------
    hysteresis : BoucWenParams
        ``D_h, A_h`` (unit of w per unit of z), ``B_h, Gamma_h`` (per unit of z), n_w outputs x n_z inputs.
    A : array_like, shape (m, m)
        State matrix (discrete time, sample time ``sample_time_s``), stable.
    B_u, B_w : array_like, shape (m, k), (m, n_w)
        Input matrices of the voltages (per V) and of the hysteresis output (per µm).
    C : array_like, shape (n, m)
        Output matrix, µm per unit of state.
    D_u, D_w : array_like, shape (n, k), (n, n_w)
        Feed-through of the voltages (µm/V) and of the hysteresis output (1).
    C_z, D_zu : array_like, shape (n_z, m), (n_z, k)
        The hysteresis input from the states and from the voltages.
    sample_time_s : float
        Sample time ``Ts``, s (0 for a static model: order 0, no time).
    inputs, outputs : tuple of str, optional
        Names of the device's k inputs and n outputs (default ``u1..``, ``y1..``).

    Raises
    ------
    InputError
        Inconsistent shapes, non-finite entries, an unstable ``A`` (a pole of modulus >= 1), a non-positive
        sample time for a dynamic model, an order above ``MAX_ORDER``.
    """

    hysteresis: BoucWenParams
    A: FloatArray
    B_u: FloatArray
    B_w: FloatArray
    C: FloatArray
    D_u: FloatArray
    D_w: FloatArray
    C_z: FloatArray
    D_zu: FloatArray
    sample_time_s: float = 0.0
    inputs: tuple[str, ...] = field(default=())
    outputs: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        if not isinstance(self.hysteresis, BoucWenParams):
            raise InputError("hysteresis must be a BoucWenParams")
        nw, nz = self.hysteresis.shape
        A = np.array(self.A, dtype=np.float64)
        m = A.shape[0] if A.ndim == 2 else 0
        k = np.shape(self.D_u)[1] if np.ndim(self.D_u) == 2 else len(self.inputs)
        n = np.shape(self.D_u)[0] if np.ndim(self.D_u) == 2 else len(self.outputs)
        if m > MAX_ORDER:
            raise InputError(f"order {m}: this version supports at most {MAX_ORDER} states")
        for name, shape in _shapes(m, k, n, nz, nw).items():
            object.__setattr__(self, name, _any_matrix(name, getattr(self, name), shape))
        ts = float(self.sample_time_s)
        if m and not (math.isfinite(ts) and ts > 0):
            raise InputError(f"a dynamic model needs a positive sample time, got {self.sample_time_s} s")
        object.__setattr__(self, "sample_time_s", ts)
        if m:
            radius = float(np.max(np.abs(np.linalg.eigvals(self.A))))
            if not radius <= MAX_POLE_RADIUS:
                raise InputError(f"the dynamics are not stable: a pole of modulus {radius:.6g} (must be below 1)")
        inputs, outputs = channel_names(self.inputs, self.outputs, k, n)
        object.__setattr__(self, "inputs", inputs)
        object.__setattr__(self, "outputs", outputs)

    @classmethod
    def static(cls, params: BoucWenParams) -> DynamicModel:
        """The paper's model as the case of order 0: ``z = u``, ``y = w = D u - h``.

        Parameters
        ----------
        params : BoucWenParams
            The static model.

        Returns
        -------
        DynamicModel
        """
        n, k = params.shape
        return cls(hysteresis=params, A=np.zeros((0, 0)), B_u=np.zeros((0, k)), B_w=np.zeros((0, n)),
                   C=np.zeros((n, 0)), D_u=np.zeros((n, k)), D_w=np.eye(n), C_z=np.zeros((k, 0)), D_zu=np.eye(k),
                   inputs=params.inputs, outputs=params.outputs)

    @property
    def order(self) -> int:
        """The number of states m of the linear dynamics (0: static)."""
        return int(self.A.shape[0])

    @property
    def structure(self) -> str:
        """``static`` (order 0), ``cascade`` (``C_z = 0``) or ``feedback``."""
        if self.order == 0:
            return "static"
        return "cascade" if not np.any(self.C_z) else "feedback"

    @property
    def n_inputs(self) -> int:
        """Number of inputs k."""
        return int(self.D_u.shape[1])

    @property
    def n_outputs(self) -> int:
        """Number of outputs n."""
        return int(self.D_u.shape[0])

    @property
    def poles(self) -> NDArray[np.complex128]:
        """The poles of the linear dynamics (eigenvalues of ``A``, discrete time)."""
        return np.linalg.eigvals(self.A).astype(np.complex128) if self.order else np.zeros(0, dtype=np.complex128)

    def dc_gain(self) -> FloatArray:
        """The steady-state gain (n, k), µm/V, of the model with the hysteresis state held at h = 0 (w = D_h z).

        For a static model it is ``D``.  The steady state solves ``x = A x + B_u u + B_w D_h z`` with
        ``z = C_z x + D_zu u``.

        Returns
        -------
        ndarray, shape (n, k)

        Raises
        ------
        InputError
            ``I - A - B_w D_h C_z`` is singular: the small-signal loop has no steady state.
        """
        Dh = self.hysteresis.D
        direct = self.D_u + self.D_w @ Dh @ self.D_zu
        if self.order == 0:
            return direct
        loop = np.eye(self.order) - self.A - self.B_w @ Dh @ self.C_z
        if np.linalg.cond(loop) > 1e12:
            raise InputError("the model has no DC gain at h = 0 (I - A - B_w D_h C_z is singular)")
        x = np.linalg.solve(loop, self.B_u + self.B_w @ Dh @ self.D_zu)
        return direct + (self.C + self.D_w @ Dh @ self.C_z) @ x

    def linear_dict(self) -> dict[str, Any]:
        """The linear part as plain JSON-serialisable data (the ``dynamics`` table of a parameter file).

        Returns
        -------
        dict
            ``structure``, ``order``, ``sample_time_s``, ``hysteresis_inputs``, ``hysteresis_outputs`` and the
            matrices of :data:`LINEAR_FIELDS` as nested lists.
        """
        body: dict[str, Any] = {"structure": self.structure, "order": self.order,
                                "sample_time_s": self.sample_time_s,
                                "hysteresis_inputs": list(self.hysteresis.inputs),
                                "hysteresis_outputs": list(self.hysteresis.outputs)}
        body.update({name: getattr(self, name).tolist() for name in LINEAR_FIELDS})
        return body

    @classmethod
    def from_linear_dict(cls, hysteresis: BoucWenParams, body: Any, *, inputs: Any, outputs: Any) -> DynamicModel:
        """The model from its hysteresis and a ``dynamics`` table (:meth:`linear_dict`).

        Parameters
        ----------
        hysteresis : BoucWenParams
            The hysteresis (n_w x n_z), named after ``hysteresis_outputs`` and ``hysteresis_inputs``.
        body : mapping
            The table.
        inputs, outputs : sequence of str
            The device's input and output names.

        Returns
        -------
        DynamicModel

        Raises
        ------
        KeyError
            A matrix missing.
        InputError
            As for :class:`DynamicModel`, or a ``structure`` or ``order`` that the matrices contradict.
        """
        model = cls(hysteresis=hysteresis, sample_time_s=float(body["sample_time_s"]), inputs=tuple(inputs),
                    outputs=tuple(outputs), **{name: body[name] for name in LINEAR_FIELDS})
        if body.get("structure", model.structure) != model.structure:
            raise InputError(f"structure {body.get('structure')!r}, but the matrices make a {model.structure} model")
        if int(body.get("order", model.order)) != model.order:
            raise InputError(f"order {body.get('order')}, but A has {model.order} states")
        return model

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, DynamicModel):
            return NotImplemented
        return (self.hysteresis == other.hysteresis and self.inputs == other.inputs and self.outputs == other.outputs
                and self.sample_time_s == other.sample_time_s
                and all(np.array_equal(getattr(self, f), getattr(other, f)) for f in LINEAR_FIELDS))

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class State:
    """The state of a :class:`DynamicModel` at one sample.

    Parameters
    ----------
    x : ndarray, shape (m,)
        The linear dynamics' states at this sample.
    h : ndarray, shape (n_w,)
        The hysteresis state, µm: at this sample when ``z`` is None, else at the sample before.
    z : ndarray, shape (n_z,), optional
        The hysteresis input at the sample before (a continuation: the first sample's step of ``h`` goes from
        it); None when there is none (a start from ``h``).
    """

    x: FloatArray
    h: FloatArray
    z: FloatArray | None = None


@njit(**_NJIT)
def _lfr_kernel(A, Bu, Bw, C, Du, Dw, Cz, Dzu, Dh, Ah, Bh, Gh, U, x, h, zp, prev, Y, W):  # pragma: no cover
    """Walk the samples of ``U``: write ``Y`` (N, n) and, if it has N rows, ``W`` (N, n_w) the hysteresis output.  ``x`` (m,) ends at sample N, ``h`` (n_w,) and ``zp``
    (n_z,) at sample N - 1; with ``prev`` the first sample's step of ``h`` goes from ``zp``.  Returns 0, or 1
    (non-finite), 2 (a step too large to integrate)."""
    N, k = U.shape
    m = A.shape[0]
    n = C.shape[0]
    nz = Cz.shape[0]
    nw = Dh.shape[0]
    mh = min(nz, nw)
    sg = np.empty(mh)
    for j in range(mh):
        sg[j] = 1.0 if h[j] >= 0.0 else -1.0
    z = np.empty(nz)
    dz = np.empty(nz)
    w = np.empty(nw)
    xn = np.empty(m)
    work = np.empty((7, max(nz, nw)))
    M = np.empty((nw, mh))
    for q in range(N):
        for i in range(nz):
            acc = 0.0
            for j in range(m):
                acc += Cz[i, j] * x[j]
            for j in range(k):
                acc += Dzu[i, j] * U[q, j]
            z[i] = acc
        if q > 0 or prev:
            moved = False
            for i in range(nz):
                dz[i] = z[i] - zp[i]
                if not abs(dz[i]) < 1e300:
                    return 1
                if dz[i] != 0.0:
                    moved = True
            if moved and not general_step(h, sg, dz, Ah, Bh, Gh, work, M):
                return 2
        for i in range(nz):
            zp[i] = z[i]
        for i in range(nw):
            acc = -h[i]
            for j in range(nz):
                acc += Dh[i, j] * z[j]
            w[i] = acc
            if W.shape[0] == N:
                W[q, i] = acc
        for i in range(n):
            acc = 0.0
            for j in range(m):
                acc += C[i, j] * x[j]
            for j in range(k):
                acc += Du[i, j] * U[q, j]
            for j in range(nw):
                acc += Dw[i, j] * w[j]
            Y[q, i] = acc
        for i in range(m):
            acc = 0.0
            for j in range(m):
                acc += A[i, j] * x[j]
            for j in range(k):
                acc += Bu[i, j] * U[q, j]
            for j in range(nw):
                acc += Bw[i, j] * w[j]
            xn[i] = acc
        for i in range(m):
            x[i] = xn[i]
        if not math.isfinite(Y[q, 0]):
            return 1
    return 0


def _inputs(model: DynamicModel, U: ArrayLike) -> FloatArray:
    arr = np.ascontiguousarray(U, dtype=np.float64)
    if arr.ndim == 1 and model.n_inputs == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != model.n_inputs or arr.shape[0] < 1:
        raise InputError(f"U must have shape (N, {model.n_inputs}) in V with N >= 1, got {arr.shape}")
    return arr


def _start(model: DynamicModel, state: State | None) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    m, nw, nz = model.order, model.hysteresis.n_outputs, model.hysteresis.n_inputs
    if state is None:
        return np.zeros(m), np.zeros(nw), None
    x = np.array(state.x, dtype=np.float64).reshape(-1)
    h = np.array(state.h, dtype=np.float64).reshape(-1)
    z = None if state.z is None else np.array(state.z, dtype=np.float64).reshape(-1)
    if x.shape != (m,) or h.shape != (nw,) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(h))):
        raise InputError(f"the initial state must be {m} finite states x and {nw} finite hysteresis states h (µm)")
    if z is not None and (z.shape != (nz,) or not np.all(np.isfinite(z))):
        raise InputError(f"the previous hysteresis input z must be {nz} finite values")
    return x, h, z


def simulate_dynamic(model: DynamicModel, U: ArrayLike, *, state: State | None = None,
                     return_state: bool = False, hysteresis_output: FloatArray | None = None) -> Any:
    """The outputs ``Y`` (N, n) in µm of the model for the inputs ``U`` (N, k) in V (module docstring).

    Parameters
    ----------
    model : DynamicModel
        The model.
    U : array_like, shape (N, k)
        Input voltages, V, one row per sample (sample time ``model.sample_time_s``).
    state : State, optional
        The state at the first sample (default zero: at rest, the hysteresis depoled).
    return_state : bool, optional
        Also return the state after the last sample: the start of a continuation (``x`` at sample N, ``h``
        and ``z`` at sample N - 1, so that the continuation's first step of ``h`` goes on from there).
    hysteresis_output : ndarray, shape (N, n_w), optional
        A writable C-contiguous float64 array that receives the hysteresis output ``w`` of each sample.

    Returns
    -------
    ndarray, shape (N, n), or (ndarray, State)
        The outputs, µm (and the final state).

    Raises
    ------
    InputError
        Inputs or state of the wrong shape, non-finite values, a step of ``z`` too large to integrate.

    Examples
    --------
    >>> import numpy as np
    >>> from mbwpipe import BoucWenParams
    >>> from mbwpipe.dynamics import DynamicModel, simulate_dynamic
    >>> p = BoucWenParams(D=[[0.17]], A=[[0.06]], B=[[0.007]], Gamma=[[0.0016]])
    >>> Y = simulate_dynamic(DynamicModel.static(p), np.linspace(0.0, 200.0, 101))
    >>> Y.shape
    (101, 1)
    """
    Ua = _inputs(model, U)
    x, h, z = _start(model, state)
    zp = np.zeros(model.hysteresis.n_inputs) if z is None else z
    Y = np.empty((Ua.shape[0], model.n_outputs))
    hp = model.hysteresis
    W = np.empty((0, hp.n_outputs)) if hysteresis_output is None else hysteresis_output
    if W.shape[0] and (W.shape != (Ua.shape[0], hp.n_outputs) or W.dtype != np.float64
                       or not W.flags.c_contiguous or not W.flags.writeable):
        raise InputError(f"hysteresis_output must be a writable C-contiguous float64 array of shape "
                         f"{(Ua.shape[0], hp.n_outputs)}")
    status = _lfr_kernel(model.A, model.B_u, model.B_w, model.C, model.D_u, model.D_w, model.C_z, model.D_zu,
                         hp.D, hp.A, hp.B, hp.Gamma, Ua, x, h, zp, z is not None, Y, W)
    if status == 1 or not np.all(np.isfinite(Y)):
        raise InputError("the simulation diverged or U has non-finite samples")
    if status == 2:
        raise InputError("a step of the hysteresis input too large to integrate")
    return (Y, State(x=x, h=h, z=zp)) if return_state else Y


def periodic_state(model: DynamicModel, U: ArrayLike, *, max_periods: int = 50, rtol: float = 1e-9) -> State:
    """The state at the start of the periodic steady state for one period ``U`` of a periodic input.

    The period is simulated again and again from the state the previous one ended in (a stable linear part
    forgets its start; the hysteresis settles on its periodic loop within a period or two) until the state at
    the period's start changes by less than ``rtol`` of its size.

    Parameters
    ----------
    model : DynamicModel
        The model.
    U : array_like, shape (N, k)
        One period of the input, V.
    max_periods : int, optional
        The most periods simulated.
    rtol : float, optional
        Relative change of the state at which it is taken as periodic.

    Returns
    -------
    State
        The state at the period's first sample (a continuation: ``h`` and ``z`` at the period's last sample).

    Raises
    ------
    InputError
        As for :func:`simulate_dynamic`.
    """
    Ua = _inputs(model, U)
    _, state = simulate_dynamic(model, Ua, return_state=True)
    for _ in range(max(1, max_periods) - 1):
        _, end = simulate_dynamic(model, Ua, state=state, return_state=True)
        size = max(float(np.max(np.abs(end.x), initial=0.0)), float(np.max(np.abs(end.h), initial=0.0)), 1e-300)
        change = max(float(np.max(np.abs(end.x - state.x), initial=0.0)),
                     float(np.max(np.abs(end.h - state.h), initial=0.0)))
        state = end
        if change <= rtol * size:
            break
    return state


def estimate_state(model: DynamicModel, U: ArrayLike, Y: ArrayLike, n_samples: int, *,
                   start: State | None = None, hysteresis: bool = False, iterations: int | None = None,
                   ridge: float = 1e-9) -> State:
    """The state at the first sample that makes the model match the first measured samples.

    Gauss-Newton on the linear dynamics' states ``x[0]`` and, with ``hysteresis`` or for a static model (whose
    only state it is), on the hysteresis state ``h`` too: the sensitivity of the first ``n_samples`` outputs
    to each state is taken by finite differences on those samples alone, the step solved by least squares
    with a small ridge (states the samples do not observe stay where they were) and halved until it lowers
    the squared error.  Nothing else of the measured output is used.

    Parameters
    ----------
    model : DynamicModel
        The model.
    U : array_like, shape (N, k)
        Input voltages, V (at least ``n_samples`` rows).
    Y : array_like, shape (>= n_samples, n)
        Measured outputs, µm; rows from ``n_samples`` on are not read.
    n_samples : int
        How many first samples to match.
    start : State, optional
        The state to start from (default zero; e.g. the periodic state).  A continuation (``z`` given) stays
        one: its ``h`` (at the sample before) is the one estimated.
    hysteresis : bool, optional
        Also estimate the hysteresis state ``h`` (µm); always done for a static model (order 0).
    iterations : int, optional
        Sensitivities taken at most (default 2 for ``x`` alone, where one is exact for a cascade; 10 with
        ``h``, on which the outputs depend nonlinearly).  A sensitivity serves further Gauss-Newton steps while
        each lowers the squared error by at least a factor 4; the steps stop once one changes nothing.
    ridge : float, optional
        Tikhonov weight, relative to the largest squared singular value of the sensitivity.

    Returns
    -------
    State

    Raises
    ------
    InputError
        Shapes that do not match, ``n_samples`` below 1 or above the record's length.
    """
    Ua = _inputs(model, U)
    Ym = np.asarray(Y, dtype=np.float64)
    if not 1 <= n_samples <= min(Ua.shape[0], Ym.shape[0]) or Ym.ndim != 2 or Ym.shape[1] != model.n_outputs:
        raise InputError(f"need 1 <= n_samples <= the record's length and Y of {model.n_outputs} columns, "
                         f"got n_samples={n_samples}, Y {Ym.shape}")
    x, h, z = _start(model, start)
    m = model.order
    with_h = hysteresis or m == 0
    n_par = m + (h.size if with_h else 0)
    if n_par == 0:
        return State(x=x, h=h, z=z)
    Uq, target = Ua[:n_samples], Ym[:n_samples].reshape(-1)

    def split(p: FloatArray) -> State:
        return State(x=p[:m].copy(), h=p[m:].copy() if with_h else h, z=z)

    def outputs(p: FloatArray) -> FloatArray:
        return simulate_dynamic(model, Uq, state=split(p)).reshape(-1)

    p = np.concatenate([x, h]) if with_h else x
    blocks = [slice(0, m), slice(m, n_par)]

    def sensitivity(p: FloatArray, base: FloatArray) -> tuple[FloatArray, FloatArray]:
        J = np.empty((base.size, n_par))
        for block in blocks:
            eps = 1e-6 * max(float(np.max(np.abs(p[block]), initial=0.0)), 1.0)
            for i in range(block.start, block.stop):
                pi = p.copy()
                pi[i] += eps
                J[:, i] = (outputs(pi) - base) / eps
        JtJ = J.T @ J
        top = float(np.linalg.eigvalsh(JtJ)[-1])  # the largest squared singular value of J
        return J, JtJ + (ridge * top if top > 0 else ridge) * np.eye(n_par)

    base = outputs(p)
    cost = float(np.sum((target - base) ** 2))
    budget = max(1, (10 if with_h else 2) if iterations is None else iterations)
    sens: tuple[FloatArray, FloatArray] | None = None
    fresh = False
    while True:
        if sens is None:
            if budget == 0:
                break
            sens, fresh, budget = sensitivity(p, base), True, budget - 1
        J, normal = sens
        step = np.linalg.solve(normal, J.T @ (target - base))
        for _halving in range(10):
            trial = p + step
            new = outputs(trial)
            new_cost = float(np.sum((target - new) ** 2))
            if new_cost <= cost:
                break
            step = 0.5 * step
        else:  # no descent along this step: with a fresh sensitivity p is a minimum, else take a fresh one
            if fresh:
                break
            sens = None
            continue
        moved = float(np.max(np.abs(trial - p)))
        p, base, cost, old, fresh = trial, new, new_cost, cost, False
        if moved <= 1e-12 * max(float(np.max(np.abs(p))), 1.0) or old - cost <= 1e-12 * old:
            break
        if cost > 0.25 * old:  # slow progress: the sensitivity has changed, take it again (else keep it: cheap steps)
            sens = None
    return split(p)


#: The periods :func:`periodic_state` simulates at most in :func:`predict_outputs`.
PREDICT_PERIODS = 50


def predict_outputs(model: DynamicModel, U: ArrayLike, Y: ArrayLike | None = None, *,
                    initial_samples: int | None = None, periodic: bool = False) -> FloatArray:
    """The model's outputs for one record: from rest, from the periodic steady state, refined on first samples.

    The prediction of :doc:`/guide/predict` and of the benchmark's figure: with ``periodic`` the record is one period of
    a periodic input and the start is its periodic steady state (:func:`periodic_state`); with
    ``initial_samples`` the start (linear and hysteresis states) is then estimated from the first
    ``initial_samples`` measured outputs (:func:`estimate_state`), which is all of ``Y`` that is used.

    Parameters
    ----------
    model : DynamicModel
        The model.
    U : array_like, shape (N, k)
        Inputs, V.
    Y : array_like, shape (N, n), optional
        Measured outputs, µm (needed with ``initial_samples``).
    initial_samples : int, optional
        Estimate the start from this many first measured samples (default: no estimate).
    periodic : bool, optional
        Start from the periodic steady state of ``U`` taken as one period (default: from rest).

    Returns
    -------
    ndarray, shape (N, n)
        Outputs, µm.

    Raises
    ------
    InputError
        As for :func:`simulate_dynamic` and :func:`estimate_state`.
    """
    Ua = _inputs(model, U)
    state: State | None = periodic_state(model, Ua, max_periods=PREDICT_PERIODS) if periodic else None
    if initial_samples is not None:
        if Y is None:
            raise InputError("initial_samples needs the measured outputs Y")
        Ym = np.asarray(Y, dtype=np.float64)
        state = estimate_state(model, Ua, Ym[:initial_samples], initial_samples, start=state, hysteresis=True)
    return simulate_dynamic(model, Ua, state=state)
