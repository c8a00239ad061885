"""The augmented compensator as a stream: one reference sample in, one command out, as on a real-time target.

Model inverted (Sec. V extended to the diagnosed effects):

    c = amp(u)                     per input, the amplifier's first-order lag (dynamics effect)
    w = D c - h(c) + E(c)          Eq. 4 with the creep and asymmetry stages in the file's order
    y = G(z) w                     per output, the bending modes (dynamics effect)

inverted stage by stage from the output: ``w_ref = G^-1 y_ref`` by preview inversion (:mod:`mbwpipe._preview`,
a fixed delay of ``preview`` samples), then the inverse-multiplicative compensator of the static part,
``c = clip(P (w_ref + h(c) - E(c)))`` (Eq. 17-18, solved at every sample), then ``u = amp^-1(c)``.  Where the
file lists creep or asymmetry after the dynamics table (the modes filter the hysteresis core only, and those
stages add after them: ``y = G w_core + E``), the compensator runs two passes: the first with the modes on
everything gives the effects after the modes, E1, at its commands; the second compensates ``r + (G - 1) E1``.
Drift is not predictable and is not compensated.

:class:`Streaming` carries every state between calls (hysteresis, creep elements, the inverse filters'
histories, the amplifiers); the offline export (:func:`stream_command`) runs the same compiled engine over the
whole reference (padded with its last sample for the preview), so both give the same commands.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _stream as S
from ._arrays import mean_rate_hz
from ._compensator import CompensateOptions, _limits, inverse_gain
from ._kernels import stream_kernel
from ._preview import MAX_ORDER, amplifier_decays, dynamics_inverses, dynamics_transfers
from ._stream import PASS1_MAXIT, PASS1_TOL_V
from .effects import REFERENCE_V, Asymmetry, Creep, Dynamics
from .errors import InputError
from .model import BoucWenParams

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
UNIFORM_RTOL = 0.01  # sample intervals within this relative spread count as one


@dataclass(frozen=True)
class Layout:
    """The engine's arrays for one compensator (:mod:`mbwpipe._stream`).

    Parameters
    ----------
    ci : ndarray of int64
        Sizes, flags and offsets.
    cf : ndarray of float64
        Parameters (V, µm, their ratios; decays per sample).
    st0 : ndarray of float64
        The state at rest (before the first sample).
    preview : int
        Samples of the future the dynamics inverse reads: one pass's delay.
    info : dict
        JSON-serialisable description (effects inverted, preview, sample rate).
    after_modes : ndarray, shape (n, 2, MAX_ORDER + 1), optional
        When the file lists creep or asymmetry after the dynamics (the modes filter the core and the stages
        before them only): per output the numerator and denominator of G - 1 in z^-1, for the second pass
        (:class:`Streaming`); None otherwise.
    """

    ci: IntArray
    cf: FloatArray
    st0: FloatArray
    preview: int
    info: dict[str, Any]
    after_modes: FloatArray | None = None

    @property
    def passes(self) -> int:
        """1, or 2 when stages act after the modes."""
        return 1 if self.after_modes is None else 2


def _augmented_effects(params: BoucWenParams, tables: Sequence[Mapping[str, Any]], rate_hz: float) -> list[Any]:
    from .augmented import build_augmented

    return list(build_augmented(params, tables, sample_rate_hz=rate_hz))


def build_layout(params: BoucWenParams, tables: Sequence[Mapping[str, Any]], *, sample_rate_hz: float,
                 P: FloatArray, limit_v: FloatArray, exact: bool = True, max_iter: int = 1000,
                 tol_v: float = 1e-9) -> Layout:
    """Lay out the streaming compensator of an augmented model.

    Parameters
    ----------
    params : BoucWenParams
        The Bouc-Wen core.
    tables : sequence of mapping
        The augmented file's ``effects`` (creep, asymmetry, dynamics are inverted; drift is not).
    sample_rate_hz : float
        The reference's sample rate, Hz.
    P : ndarray, shape (k, n)
        The inverse gain D^-1 or D^+, V/µm.
    limit_v : ndarray, shape (k,)
        Amplifier limits, V.
    exact : bool
        Solve the algebraic loop at every sample (else the previous sample's state, a unit delay).
    max_iter : int
        Iteration cap per sample.
    tol_v : float
        Convergence tolerance, V.

    Returns
    -------
    Layout

    Raises
    ------
    InputError
        Tables the effects refuse, or more than one dynamics table.
    """
    if not (np.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise InputError("the sample rate must be a positive number of Hz")
    n, k = params.shape
    m = min(n, k)
    dt = 1.0 / sample_rate_hz
    fx = _augmented_effects(params, tables, sample_rate_hz)
    dyn = [e for e in fx if isinstance(e, Dynamics)]
    if len(dyn) > 1:
        raise InputError("the compensator inverts one dynamics table; merge the modes into one")
    dynamics = dyn[0] if dyn else None
    inverses = dynamics_inverses(dynamics, n, dt)
    L = max(inv.preview for inv in inverses)
    F = L + 2
    Q = MAX_ORDER
    stages: list[tuple[int, int, int, int, int, int]] = []
    # stages listed after the dynamics act after the modes (input-driven ones: the second pass takes them out
    # of the modes' filtering); output-driven ones there are taken as before the modes
    dyn_at = next((i for i, e in enumerate(fx) if isinstance(e, Dynamics)), len(fx))
    after: list[str] = []
    stage_f: list[float] = []
    el_axis: list[int] = []
    el_f: list[float] = []
    creep_g: list[float] = []  # per stage and output: sum of w (1 - a) over its creep elements
    for pos_fx, e in enumerate(fx):
        post = int(pos_fx > dyn_at and getattr(e, "driver", "input") == "input")
        if pos_fx > dyn_at and not isinstance(e, Dynamics):
            after.append(e.name if post else f"{e.name} (output-driven: taken before the modes)")
        if isinstance(e, Creep):
            e0 = len(el_axis)
            taus = np.asarray(e.time_constants_s, dtype=np.float64)
            decays = np.where(taus > 0, np.exp(-dt / np.where(taus > 0, taus, 1.0)), 0.0)
            for a, i in enumerate(e.axes):
                w = np.full(taus.size, e.gain_per_decade[a]) if e.weights is None else e.weights[a]
                for ell in range(taus.size):
                    el_axis.append(i)
                    el_f += [float(decays[ell]), float(w[ell])]
            stages.append((1, 0 if e.driver == "input" else 1, 0, e0, len(el_axis) - e0, post))
            stage_f += [0.0] * (2 * n)
            g = np.zeros(n)
            for e_ in range(e0, len(el_axis)):
                g[el_axis[e_]] += el_f[2 * e_ + 1] * (1.0 - el_f[2 * e_])
            creep_g += g.tolist()
        elif isinstance(e, Asymmetry):
            coef = np.zeros((n, 2))
            for a, i in enumerate(e.axes):
                coef[i] = (float(e.even_fraction[a]), float(np.sum(np.abs(params.D[i]))) * REFERENCE_V)
            coef[coef[:, 1] == 0, 0] = 0.0  # an output no input moves has no even part
            stages.append((2, 0 if e.driver == "input" else 1, int(e.power), 0, 0, post))
            stage_f += coef.ravel().tolist()
            creep_g += [0.0] * n
    blocks_f: list[tuple[str, Any]] = [
        ("D", params.D), ("A", params.A), ("B", params.B), ("G", params.Gamma), ("P", P), ("lim", limit_v),
        ("amp", amplifier_decays(dynamics, k, dt)),
        ("fir", np.array([np.pad(inv.fir, (0, F - inv.fir.size)) for inv in inverses])),
        ("num", np.array([inv.num for inv in inverses])), ("den", np.array([inv.den for inv in inverses])),
        ("stg", np.array(stage_f)), ("el", np.array(el_f)), ("tol", np.array([tol_v])), ("cg", np.array(creep_g)),
    ]
    cf_parts, offsets = [], {}
    pos = 0
    for name, arr in blocks_f:
        flat = np.ascontiguousarray(arr, dtype=np.float64).ravel()
        offsets[name] = pos
        cf_parts.append(flat)
        pos += flat.size
    cf = np.concatenate(cf_parts)
    ci_tail: list[int] = []
    stg_off = S.HEADER
    for st in stages:
        ci_tail += list(st)
    elax_off = S.HEADER + len(ci_tail)
    ci_tail += el_axis
    axo_off = S.HEADER + len(ci_tail)
    ci_tail += [inv.order for inv in inverses]
    state_sizes = [("hist", F * n), ("v", n * (Q + 1)), ("w", n * (Q + 1)), ("h", n), ("sg", m),
                   ("uc", 3 * k), ("acc", len(el_axis)), ("E", n), ("q", 1), ("agg", n * max(len(stages), 1))]
    st_off = {}
    pos = 0
    for name, size in state_sizes:
        st_off[name] = pos
        pos += size
    st0 = np.zeros(pos)
    st0[st_off["sg"]:st_off["sg"] + m] = 1.0  # h = 0 at rest: the orthant of +0 (as the kernels start)
    header = np.zeros(S.HEADER, dtype=np.int64)
    header[[S.CI_N, S.CI_K, S.CI_M, S.CI_L, S.CI_EXACT, S.CI_MAXIT, S.CI_NST, S.CI_NEL, S.CI_O]] = (
        n, k, m, L, int(exact), int(max_iter), len(stages), len(el_axis), Q)
    for idx, name in zip((S.CF_D, S.CF_A, S.CF_B, S.CF_G, S.CF_P, S.CF_LIM, S.CF_AMP, S.CF_FIR, S.CF_NUM,
                          S.CF_DEN, S.CF_STG, S.CF_EL, S.CF_TOL, S.CF_CG),
                         ("D", "A", "B", "G", "P", "lim", "amp", "fir", "num", "den", "stg", "el", "tol", "cg")):
        header[idx] = offsets[name]
    header[S.CI_STG], header[S.CI_ELAX], header[S.CI_AXO] = stg_off, elax_off, axo_off
    for idx, name in zip((S.ST_HIST, S.ST_V, S.ST_W, S.ST_H, S.ST_SG, S.ST_UC, S.ST_ACC, S.ST_E, S.ST_Q, S.ST_AGG),
                         ("hist", "v", "w", "h", "sg", "uc", "acc", "E", "q", "agg")):
        header[idx] = st_off[name]
    ci = np.concatenate([header, np.asarray(ci_tail, dtype=np.int64)])
    after_modes = None
    if dynamics is not None and any(stage[5] for stage in stages):
        after_modes = np.zeros((n, 2, Q + 1))
        for i, tf in enumerate(dynamics_transfers(dynamics, n, dt)):
            after_modes[i, 1, 0] = 1.0
            if tf is not None:
                num, den = tf
                after_modes[i, 0, :num.size] += num
                after_modes[i, 0, :den.size] -= den
                after_modes[i, 1, :den.size] = den
    where = ("the modes act on the whole output" if not after else
             "stages after the modes: " + ", ".join(after) + (
                 "; a second pass takes (G - 1) of their part out of the reference" if after_modes is not None
                 else ""))
    info = {"sample_rate_hz": float(sample_rate_hz), "preview_samples": int(L) * (1 if after_modes is None else 2),
            "inverted": [e.name for e in fx],
            "dynamics_inverse": ("preview (zero-phase-error tracking of the zeros near -1 or outside the unit "
                                 "circle); " + where if dynamics is not None else "none")}
    return Layout(ci, cf, st0, L, info, after_modes)


def layout_for(params: BoucWenParams, effects: Sequence[Mapping[str, Any]], *, sample_rate_hz: float,
               options: Any = None) -> Layout:
    """The layout of the compensator of ``params`` with ``effects`` and ``options`` (what :class:`Streaming` and
    the C export run).

    Parameters
    ----------
    params : BoucWenParams
        The Bouc-Wen core.
    effects : sequence of mapping
        The augmented file's ``effects`` (``()``: the classical compensator).
    sample_rate_hz : float
        Sample rate of the reference, Hz.
    options : CompensateOptions, optional
        Limits, loop, tolerance, pseudo-inverse.

    Returns
    -------
    Layout

    Raises
    ------
    InputError
        As :func:`build_layout`, or a singular D without ``pinv``.
    """
    opts = options or CompensateOptions()
    return build_layout(params, effects, sample_rate_hz=sample_rate_hz, P=inverse_gain(params.D, pinv=opts.pinv),
                        limit_v=_limits(opts, params.n_inputs), exact=opts.loop == "exact", max_iter=opts.max_iter,
                        tol_v=opts.tol_v)


class Streaming:
    """The augmented compensator, one sample at a time, as on a real-time board.

    ``step(y_ref)`` takes the reference at sample q (µm, one per output) and returns the command (V, one
    per input) for sample ``q - preview``: the dynamics inverse reads ``preview`` samples ahead, so the
    commands come out delayed by that many samples (0 V while none is due).  ``block(R)`` does the same for
    several samples in one call; ``flush()`` feeds the last reference sample ``preview`` more times and
    returns the commands still due.  ``reset()`` returns to rest.

    Parameters
    ----------
    params : BoucWenParams
        The Bouc-Wen core.
    effects : sequence of mapping
        An augmented parameter file's ``effects`` tables (``()``: the classical compensator, Eq. 17-18).
    sample_rate_hz : float
        Sample rate of the reference, Hz.
    options : CompensateOptions, optional
        Limits, loop, tolerance, pseudo-inverse.

    Raises
    ------
    InputError
        Tables the effects refuse, a singular D without ``pinv``, or a bad sample rate.
    """

    def __init__(self, params: BoucWenParams, effects: Sequence[Mapping[str, Any]] = (), *, sample_rate_hz: float,
                 options: Any = None) -> None:
        self.params = params
        self.layout = layout_for(params, effects, sample_rate_hz=sample_rate_hz, options=options)
        self.preview = self.layout.preview * self.layout.passes
        self._kernel = stream_kernel(params.n_outputs, params.n_inputs)
        n = params.n_outputs
        self._state = self.layout.st0.copy()
        self._stats = np.zeros(S.STATS, dtype=np.int64)
        self._r1 = np.zeros((1, n))  # the last reference sample fed (flush holds it)
        self._u1 = np.zeros((1, params.n_inputs))
        self._no_e = np.zeros((1, n))  # the kernel's output of the effects after the modes, not wanted
        self._fed = False
        if self.layout.passes == 2:  # the second pass: its own engine state, G - 1's, the reference delayed
            self._state1 = self.layout.st0.copy()
            # pass 1 needs only E1, the effects after the modes at its commands: solved to PASS1_TOL_V by one
            # Newton step with the effects held at the last sample's (their change over one sample moves the
            # commands by ~0.1 V at 100 Hz, E1 by < 1 nm; on the model itself 0.023 -> 0.025 % of range with a
            # 373 Hz mode); the unit-delay loop there cost 0.1 % of range
            self._cf1 = self.layout.cf.copy()
            self._cf1[self.layout.ci[S.CF_TOL]] = max(PASS1_TOL_V, float(self.layout.cf[self.layout.ci[S.CF_TOL]]))
            self._ci1 = self.layout.ci.copy()
            self._ci1[S.CI_MAXIT] = min(PASS1_MAXIT, int(self._ci1[S.CI_MAXIT]))
            if self._ci1[S.CI_EXACT]:
                self._ci1[S.CI_EXACT] = S.EXACT_LAGGED_E
            self._stats1 = np.zeros(S.STATS, dtype=np.int64)
            self._zi = np.zeros((n, MAX_ORDER))
            self._rdelay = np.zeros((self.layout.preview, n))
            self._fed_count = 0

    @classmethod
    def from_file(cls, path: Any, *, sample_rate_hz: float, options: Any = None) -> Streaming:
        """The compensator of a parameter file: augmented where it carries effects (from diagnose), else classical.

        Parameters
        ----------
        path : path-like
            A parameter file (``mbwpipe.params``).
        sample_rate_hz : float
            Sample rate of the reference, Hz.
        options : CompensateOptions, optional
            Limits, loop, tolerance, pseudo-inverse.

        Returns
        -------
        Streaming

        Raises
        ------
        FormatError, InputError
            An unreadable parameter file, or one the compensator refuses.
        """
        from .formats.params import read_params_file

        doc = read_params_file(path)
        return cls(doc.static_params(path, "the streaming compensator"), doc.effects, sample_rate_hz=sample_rate_hz, options=options)

    @property
    def delay_s(self) -> float:
        """The commands' delay behind the reference, s (``preview`` samples)."""
        return self.preview / self.layout.info["sample_rate_hz"]

    @property
    def stats(self) -> dict[str, int]:
        """Counts so far: ``saturated`` (of which ``bandwidth``: the amplifier's inverse asked for more than
        the limit), ``unconverged``, ``iterations`` and ``commands`` written."""
        keys = ("saturated", "bandwidth", "unconverged", "iterations", "commands")
        return dict(zip(keys, (int(v) for v in self._stats)))

    def reset(self) -> None:
        """Back to rest: every state as before the first sample."""
        self._state[:] = self.layout.st0
        self._stats[:] = 0
        self._fed = False
        if self.layout.passes == 2:
            self._state1[:] = self.layout.st0
            self._stats1[:] = 0
            self._zi[:] = 0.0
            self._rdelay[:] = 0.0
            self._fed_count = 0

    def _run(self, R: FloatArray, U: FloatArray) -> None:
        """Feed the rows of ``R`` (b, n) µm, write the commands due into ``U`` (b, k) V."""
        lay = self.layout
        if lay.passes == 1:
            self._kernel(lay.ci, lay.cf, self._state, R, U, self._stats, self._no_e)
            return
        # pass 1: the compensator that has the modes act on everything, and the part E1 of the effects after
        # the modes at its commands; pass 2: the same on r + (G - 1) E1, so that G w + E = r (E ~ E1)
        from scipy.signal import lfilter

        b, L = R.shape[0], lay.preview
        U1 = np.empty_like(U)
        E1 = np.empty_like(R)
        self._kernel(self._ci1, self._cf1, self._state1, R, U1, self._stats1, E1)
        first = min(b, max(0, L - self._fed_count))  # rows whose pass-1 command is due
        self._fed_count += b
        buf = np.concatenate([self._rdelay, R])  # the reference L samples back, then this block
        R2 = np.ascontiguousarray(buf[first:b])
        if L:
            self._rdelay[:] = buf[-L:]
        if first == b:  # nothing due from pass 1 yet (lfilter of no sample would not keep its state)
            U[:] = 0.0
            return
        for i in range(R.shape[1]):
            num, den = lay.after_modes[i]  # type: ignore[index]
            corr, self._zi[i] = lfilter(num, den, E1[first:, i], zi=self._zi[i])
            R2[:, i] += corr
        U[:first] = 0.0
        U2 = np.empty((b - first, U.shape[1]))
        self._kernel(lay.ci, lay.cf, self._state, R2, U2, self._stats, self._no_e)
        U[first:] = U2

    def step(self, y_ref: ArrayLike) -> FloatArray:
        """The command (k,) V due after the reference sample ``y_ref`` (n,) µm.

        Parameters
        ----------
        y_ref : array_like, shape (n,)
            The reference at this sample, µm.

        Returns
        -------
        ndarray, shape (k,)
            The command for the sample ``preview`` steps earlier, V.
        """
        self._r1[0] = y_ref
        self._run(self._r1, self._u1)
        self._fed = True
        return self._u1[0].copy()

    def block(self, R: ArrayLike) -> FloatArray:
        """The commands (b, k) V due after the reference samples ``R`` (b, n) µm, in one call.

        Parameters
        ----------
        R : array_like, shape (b, n)
            Reference samples, µm.

        Returns
        -------
        ndarray, shape (b, k)
            Row q: the command for the reference row q - ``preview`` (counting across calls), V.

        Raises
        ------
        InputError
            A block that is not (b, n) or holds non-finite values.
        """
        Ra = np.ascontiguousarray(R, dtype=np.float64)
        n = self.params.n_outputs
        if Ra.ndim != 2 or Ra.shape[1] != n or not np.all(np.isfinite(Ra)):
            raise InputError(f"a block of reference samples must be (b, {n}) finite values in µm")
        U = np.empty((Ra.shape[0], self.params.n_inputs))
        self._run(Ra, U)
        if Ra.shape[0]:
            self._r1[0] = Ra[-1]
            self._fed = True
        return U

    def flush(self) -> FloatArray:
        """The ``preview`` commands (preview, k) V still due, the last reference sample held.

        Returns
        -------
        ndarray, shape (preview, k)
        """
        if not self._fed or self.preview == 0:
            return np.zeros((0, self.params.n_inputs))
        return self.block(np.repeat(self._r1, self.preview, axis=0))


def stream_command(params: BoucWenParams, effects: Sequence[Mapping[str, Any]], t: FloatArray, R: FloatArray,
                   options: Any) -> tuple[FloatArray, dict[str, int], dict[str, Any]]:
    """Offline export through the streaming engine: the commands (N, k) V aligned with the reference.

    Parameters
    ----------
    params : BoucWenParams
        The Bouc-Wen core.
    effects : sequence of mapping
        The augmented file's ``effects``.
    t : ndarray, shape (N,)
        Times, s (uniform: their mean rate is the compensator's).
    R : ndarray, shape (N, n)
        The reference, µm.
    options : CompensateOptions
        Limits, loop, tolerance.

    Returns
    -------
    (ndarray, dict, dict)
        The commands, the counts (:attr:`Streaming.stats`) and the layout's description.

    Raises
    ------
    InputError
        Effects with a reference whose sample intervals differ by more than 1 %.
    """
    rate = mean_rate_hz(t)
    if effects and t.size > 2:
        dt = np.diff(t)
        if not (np.all(dt > 0) and np.ptp(dt) <= UNIFORM_RTOL * np.median(dt)):
            raise InputError("the augmented compensator's filters (creep, modes, amplifiers) are discretised for "
                             "one sample interval: give the reference on a uniform time grid")
    comp = Streaming(params, effects, sample_rate_hz=rate, options=options)
    U = comp.block(R)
    tail = comp.flush()
    U = np.concatenate([U, tail])[comp.preview:]
    return U, comp.stats, comp.layout.info
