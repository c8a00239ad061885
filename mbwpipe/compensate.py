"""compensate: the inverse-multiplicative feedforward compensator (paper Sec. V).

    U = D^-1 (y_ref + H(U))          square D                        (Eq. 16-17)
    U = D^+  (y_ref + H(U))          under- and over-actuated         (Eq. 18)

The compensator reuses the identified model: no inverse model is fitted.
It runs causally, sample by sample, as on a real-time board.  The loop
U -> H(U) -> U is algebraic; two ways to close it (``loop``):

- ``exact`` (default): at each sample the equation is solved by Newton's
  method on the command (a fixed-point step where Newton's does not lower
  the residual), each iterate integrating the model state from the previous
  sample along the straight voltage path to the candidate command, until a
  correction, or the next one as estimated from the last two, is within
  ``tol_v``;
- ``previous``: the state of the previous sample is used, U_q = P (r_q +
  h_{q-1}), as a block diagram with a unit delay would; the state then
  advances with U_q.

Commands are clamped to the amplifier limits (never beyond); saturated
samples are counted.  Baselines, so that every result can be shown against
a linear feedforward:

- ``linear``: one constant gain per axis, the secant gain of the model's
  ±200 V loop (the paper's Fig. 10 uses 20 µm / 150 V; ``linear_gain_um_per_v``
  sets it);
- ``inverse-d``: the gain matrix D^-1 (or D^+) alone, without H.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._compensator import COMPENSATORS as COMPENSATORS, LOOPS, SINGULAR_RCOND as SINGULAR_RCOND, CompensateOptions
from ._compensator import _limits, inverse_gain
from .errors import InputError
from .dynamics import DynamicModel
from .model import BoucWenParams, simulate
from .streaming import Streaming as Streaming, stream_command
from ._choices import BaselineName as BaselineName, CompensatorName as CompensatorName, LoopName as LoopName, OnSaturation as OnSaturation  # the command line's names

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Command:
    """A computed feedforward: commands and what the model expects of them.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Times, s.
    R : ndarray, shape (N, n)
        The reference, µm.
    U : ndarray, shape (N, k)
        The commands, V (within the limits).
    Y_model : ndarray, shape (N, n)
        The model output under ``U``, µm.
    n_saturated : int
        Samples where at least one command was clamped to its limit.
    n_unconverged : int
        Samples where the exact loop did not converge within ``max_iter``.
    mean_iterations : float
        Iterations of the algebraic loop's solver per sample (Newton's method; 0 for the linear baselines).
    info : dict
        JSON-serialisable settings (compensator, limits, loop, gains ...).
    """

    t: FloatArray  # (N,) s
    R: FloatArray  # (N, n) µm, the reference
    U: FloatArray  # (N, k) V, the commands (within the limits)
    Y_model: FloatArray  # (N, n) µm, the model output under U
    n_saturated: int
    n_unconverged: int
    mean_iterations: float
    info: dict[str, Any] = field(default_factory=dict)


def secant_gains(params: BoucWenParams, *, amplitude_v: float = 200.0) -> FloatArray:
    """Per-output gain of the model's ±amplitude loop on its own input, µm/V (direct outputs only).

    Parameters
    ----------
    params : BoucWenParams
        The model.
    amplitude_v : float
        Peak voltage of the loop, V.

    Returns
    -------
    ndarray, shape (min(n, k),)
        Stroke over 2 ``amplitude_v`` for outputs i < min(n, k), µm/V.
    """
    from .references import model_strokes

    m = min(params.n_outputs, params.n_inputs)
    return model_strokes(params, amplitude_v=amplitude_v)[:m] / (2 * amplitude_v)


def feedforward(params: BoucWenParams, t: ArrayLike, R: ArrayLike, options: CompensateOptions | None = None) -> Command:
    """Commands ``U`` (N, k) V that make the model follow ``R`` (N, n) µm (Eq. 17-18).

    Parameters
    ----------
    params : BoucWenParams
        The identified model.
    t : array_like, shape (N,)
        Times, s.
    R : array_like, shape (N, n)
        The reference, µm.
    options : CompensateOptions, optional
        Compensator and settings (default: bouc-wen, exact loop).

    Returns
    -------
    Command

    Raises
    ------
    InputError
        Shapes that do not match the model, non-finite references, singular D,
        or saturation with ``stop_on_saturation``.
    """
    opts = options or CompensateOptions()
    cmd = _feedforward(params, t, R, opts)
    if opts.stop_on_saturation and cmd.n_saturated:
        raise InputError(f"the reference needs more than the amplifier limits on {cmd.n_saturated} samples; "
                         "lower it or let the commands be clamped at the limits")
    return cmd


def _feedforward(params: BoucWenParams, t: ArrayLike, R: ArrayLike, opts: CompensateOptions) -> Command:
    t_arr = np.ascontiguousarray(t, dtype=np.float64).reshape(-1)
    Ra = np.ascontiguousarray(R, dtype=np.float64)
    n, k = params.shape
    if Ra.ndim != 2 or Ra.shape[1] != n or Ra.shape[0] != t_arr.size:
        raise InputError(f"the reference must be (N, {n}) µm for outputs {list(params.outputs)} with N times")
    if not (np.all(np.isfinite(Ra)) and np.all(np.isfinite(t_arr))):
        raise InputError("the reference has non-finite values")
    lim = _limits(opts, k)
    info: dict[str, Any] = {"compensator": opts.compensator, "limit_v": lim.tolist()}
    if opts.compensator == "augmented":
        return _feedforward_augmented(params, t_arr, Ra, opts)
    if opts.compensator == "bouc-wen":
        U, counts, _layout = stream_command(params, (), t_arr, Ra, opts)
        Y = simulate(params, U)
        info |= {"loop": opts.loop, "tol_v": opts.tol_v, "inverse": "D^-1" if n == k and not opts.pinv else "D^+"}
        n_sat, n_bad = counts["saturated"], counts["unconverged"]
        iters = counts["iterations"] / max(Ra.shape[0], 1)
    else:
        P = _baseline_gain(params.D, lambda: secant_gains(params), opts, info)
        U, n_sat = _linear_command(Ra, P, lim)
        Y = simulate(params, U)
        n_bad, iters = 0, 0.0
    return Command(t=t_arr, R=Ra, U=U, Y_model=Y, n_saturated=n_sat, n_unconverged=n_bad,
                   mean_iterations=iters, info=info)


def _baseline_gain(D: FloatArray, secant: Any, opts: CompensateOptions, info: dict[str, Any]) -> FloatArray:
    """The gain matrix P (k x n, V/µm) of a linear baseline; ``secant()`` gives the default gains, ``info`` is
    completed with what was used."""
    n, k = D.shape
    if opts.compensator == "inverse-d":
        info["inverse"] = "D^-1" if n == k and not opts.pinv else "D^+"
        return inverse_gain(D, pinv=opts.pinv)
    gains = (np.asarray(opts.linear_gain_um_per_v, dtype=float) if opts.linear_gain_um_per_v is not None
             else secant())
    m = min(n, k)
    if gains.size == 1:
        gains = np.full(m, float(gains[0]))
    if gains.shape != (m,) or np.any(gains == 0) or not np.all(np.isfinite(gains)):
        raise InputError(f"need 1 or {m} non-zero linear gains (µm/V)")
    P = np.zeros((k, n))
    P[np.arange(m), np.arange(m)] = 1.0 / gains
    info["gain_um_per_v"] = gains.tolist()
    return P


def _linear_command(R: FloatArray, P: FloatArray, lim: FloatArray) -> tuple[FloatArray, int]:
    """``U = P r`` per sample, clamped to the limits, and the number of samples clamped."""
    U_raw = R @ P.T
    U = np.clip(U_raw, -lim, lim)
    return U, int(np.count_nonzero(np.any(U != U_raw, axis=1)))


def _feedforward_augmented(params: BoucWenParams, t: FloatArray, R: FloatArray, opts: CompensateOptions) -> Command:
    """The inverse-multiplicative compensator of the augmented model (Bouc-Wen core + diagnosed effects).

    The streaming engine (:mod:`mbwpipe.streaming`) run over the whole reference: the dynamics (bending modes,
    amplifiers' lag) inverted with a preview of a few samples, the creep and asymmetry inside the algebraic
    loop of Eq. 17 at every sample.  Drift is not predictable and is not compensated.
    """
    from .augmented import simulate_augmented

    if not opts.effects:
        raise InputError("the augmented compensator needs a parameter file with effects (from mbwpipe diagnose)")
    U, counts, layout = stream_command(params, opts.effects, t, R, opts)
    Y = simulate_augmented(params, opts.effects, t, U)
    n, k = params.shape
    info = {"compensator": "augmented", "limit_v": _limits(opts, k).tolist(), "loop": opts.loop, "tol_v": opts.tol_v,
            "inverse": "D^-1" if n == k and not opts.pinv else "D^+", "effects": layout["inverted"],
            "preview_samples": layout["preview_samples"], "dynamics_inverse": layout["dynamics_inverse"],
            "n_bandwidth_saturated": counts["bandwidth"]}
    return Command(t=t, R=R, U=U, Y_model=Y, n_saturated=counts["saturated"], n_unconverged=counts["unconverged"],
                   mean_iterations=counts["iterations"] / max(R.shape[0], 1), info=info)


#: Why a feedback model is refused (one line, the command line's message).
FEEDBACK_REFUSAL = ("a feedback model: the hysteresis sits inside the dynamics' loop, which this version cannot "
                    "invert; a cascade model of the device can be compensated")


def dynamic_refusal(model: DynamicModel, what: str = "compensate") -> str | None:
    """Why ``what`` cannot compensate ``model`` (one line), or None when it can.

    Parameters
    ----------
    model : DynamicModel
        The model.
    what : str
        The stage or option, for the message.

    Returns
    -------
    str or None
    """
    if model.structure == "feedback":
        return FEEDBACK_REFUSAL
    if model.structure == "static":
        return None
    if np.any(model.D_u) or np.any(model.B_u):
        return ("a cascade model whose voltages also drive the dynamics directly (B_u or D_u not 0): "
                f"{what} cannot invert it yet")
    if model.D_zu.shape[0] != model.D_zu.shape[1] or not np.array_equal(model.D_zu, np.eye(model.n_inputs)):
        return f"a cascade model whose hysteresis is not driven by the voltages themselves (D_zu not I): {what} " \
               "cannot invert it yet"
    return None


def feedforward_dynamic(model: DynamicModel, t: ArrayLike, R: ArrayLike,
                        options: CompensateOptions | None = None) -> Command:
    """Commands ``U`` (N, k) V that make a model with dynamics follow ``R`` (N, n) µm.

    A **cascade** ``y = G(q) w``, ``w = D_h u - h(u)`` is inverted from the output: first the dynamics, by
    stable inversion with the whole reference as preview (:mod:`mbwpipe._stable_inverse`: ``w`` minimises
    ``sum |G w - r|^2 + lam |w|^2`` from rest, which handles zeros outside the unit circle and near -1 and a
    singular ``D_w``; least squares on the outputs where there are more outputs than hysteresis channels),
    then the hysteresis by the inverse-multiplicative compensator of Eq. 17-18 (:func:`feedforward` with the
    hysteresis as the model and ``w`` as its reference).  The baselines ``linear`` and ``inverse-d`` are the
    static gains of the whole model: its secant gain on the ±200 V loop at 0.4 Hz, or ``(G(1) D_h)^-1``.
    A static model (order 0) is :func:`feedforward` of its hysteresis.

    Parameters
    ----------
    model : DynamicModel
        The model (:attr:`mbwpipe.formats.params.ParamsFile.model`).
    t : array_like, shape (N,)
        Times, s: uniform at the model's sample time.
    R : array_like, shape (N, n)
        The reference, µm.
    options : CompensateOptions, optional
        Compensator (``bouc-wen``, ``linear``, ``inverse-d``) and settings.

    Returns
    -------
    Command
        ``Y_model`` is :func:`mbwpipe.dynamics.simulate_dynamic` of the commands, from rest.

    Raises
    ------
    InputError
        A feedback model, a cascade this version cannot invert (:func:`dynamic_refusal`), the ``augmented``
        compensator, a reference not on the model's time grid, and what :func:`feedforward` refuses.
    """
    from ._stable_inverse import preview_needed, stable_inverse, tracker
    from .dynamics import simulate_dynamic
    from .references import model_strokes

    opts = options or CompensateOptions()
    if model.structure == "static":
        return feedforward(model.hysteresis, t, R, opts)
    refusal = dynamic_refusal(model)
    if refusal:
        raise InputError(refusal)
    if opts.compensator == "augmented":
        raise InputError("the augmented compensator is for static models with diagnosed effects; a model with "
                         "dynamics is compensated by bouc-wen (its hysteresis and its dynamics inverted)")
    t_arr = np.ascontiguousarray(t, dtype=np.float64).reshape(-1)
    Ra = np.ascontiguousarray(R, dtype=np.float64)
    n, k = model.n_outputs, model.n_inputs
    if Ra.ndim != 2 or Ra.shape[1] != n or Ra.shape[0] != t_arr.size or t_arr.size < 2:
        raise InputError(f"the reference must be (N, {n}) µm for outputs {list(model.outputs)} with N >= 2 times")
    if not (np.all(np.isfinite(Ra)) and np.all(np.isfinite(t_arr))):
        raise InputError("the reference has non-finite values")
    ts = model.sample_time_s
    if not np.allclose(np.diff(t_arr), ts, rtol=1e-6, atol=0.0):
        raise InputError(f"the reference is not sampled at the model's rate ({1.0 / ts:g} Hz, uniform): the "
                         "dynamics are discrete in time; resample the reference")
    lim = _limits(opts, k)
    info: dict[str, Any] = {"compensator": opts.compensator, "limit_v": lim.tolist(), "structure": model.structure,
                            "order": model.order, "sample_time_s": ts}
    hyst = model.hysteresis
    if opts.compensator == "bouc-wen":
        track = tracker(model.A, model.B_w, model.C, model.D_w)
        W = stable_inverse(track, Ra)
        inner = feedforward(hyst, t_arr, W, opts)
        U = inner.U
        info |= {"loop": opts.loop, "tol_v": opts.tol_v, "inverse": inner.info["inverse"],
                 "dynamics_inverse": "stable inversion, linear-quadratic tracker over the whole reference",
                 "preview_samples": int(Ra.shape[0]), "preview_needed_samples": preview_needed(track),
                 "regularisation": track.lam}
        n_sat, n_bad, iters = inner.n_saturated, inner.n_unconverged, inner.mean_iterations
    else:
        from ._stable_inverse import dc_gain

        gain = dc_gain(model.A, model.B_w, model.C, model.D_w) @ hyst.D
        P = _baseline_gain(gain, lambda: model_strokes(model)[:min(n, k)] / 400.0, opts, info)
        U, n_sat = _linear_command(Ra, P, lim)
        n_bad, iters = 0, 0.0
    Y = simulate_dynamic(model, U)
    cmd = Command(t=t_arr, R=Ra, U=U, Y_model=Y, n_saturated=n_sat, n_unconverged=n_bad, mean_iterations=iters,
                  info=info)
    if opts.stop_on_saturation and cmd.n_saturated:
        raise InputError(f"the reference needs more than the amplifier limits on {cmd.n_saturated} samples; "
                         "lower it or let the commands be clamped at the limits")
    return cmd


def loop_closure_cost(params: BoucWenParams, t: ArrayLike, R: ArrayLike, options: CompensateOptions) -> dict[str, float]:
    """Model tracking RMS (µm) with the loop solved exactly and with the previous-step state.

    Parameters
    ----------
    params : BoucWenParams
        The model.
    t : array_like, shape (N,)
        Times, s.
    R : array_like, shape (N, n)
        The reference, µm.
    options : CompensateOptions
        Settings; the bouc-wen compensator is used whatever ``compensator`` says.

    Returns
    -------
    dict
        ``exact_model_rms_um``, ``exact_model_max_um``,
        ``previous_model_rms_um`` and ``previous_model_max_um``, µm.

    Raises
    ------
    InputError
        As for :func:`feedforward`.
    """
    out = {}
    for loop in LOOPS:
        cmd = feedforward(params, t, R, CompensateOptions(**{**options.__dict__, "compensator": "bouc-wen",
                                                             "loop": loop, "effects": ()}))
        out[f"{loop}_model_rms_um"] = float(np.sqrt(np.mean((cmd.Y_model - cmd.R) ** 2)))
        out[f"{loop}_model_max_um"] = float(np.max(np.abs(cmd.Y_model - cmd.R)))
    return out


def run_log(
    params: BoucWenParams,
    references: list[Any],
    rig: Any,
    options: CompensateOptions,
    *,
    baseline: str | None = "linear",
    seed: int | None = None,
    provenance: dict[str, Any] | None = None,
) -> Any:
    """Drive a simulated rig with the compensator (and a baseline) for each reference.

    Returns a run log :class:`~mbwpipe.formats.recording.Recording`: one
    experiment per reference and compensator (``<ref>`` for the chosen
    compensator, ``<ref>.<baseline>`` for the baseline), each with the
    reference R, the commands U and the measured outputs Y.

    Parameters
    ----------
    params : BoucWenParams
        The identified model.
    references : list of Reference
        The references (:class:`mbwpipe.references.Reference`).
    rig : RigConfig
        The simulated rig to drive.
    options : CompensateOptions
        The compensator.
    baseline : str, optional
        A second compensator to run for comparison; None (or the same as
        ``options.compensator``): none.
    seed : int, optional
        Seed of the rig's randomness; default the rig file's.
    provenance : dict, optional
        Stored in the run log.

    Returns
    -------
    Recording

    Raises
    ------
    InputError
        A rig whose input or output names differ from the model's, or a
        reference :func:`feedforward` refuses.
    """
    runs = [(options.compensator, options)]
    if baseline and baseline != options.compensator:
        runs.append((baseline, CompensateOptions(**{**options.__dict__, "compensator": baseline, "effects": ()})))

    def compute(ref: Any, opts: CompensateOptions) -> tuple[Command, dict[str, Any]]:
        closure = (loop_closure_cost(params, ref.t, ref.R, options)
                   if opts is options and options.compensator in ("bouc-wen", "augmented") else {})
        return feedforward(params, ref.t, ref.R, opts), ({"loop_closure": closure} if closure else {})

    return _drive(params.inputs, params.outputs, references, rig, runs, compute, seed=seed, provenance=provenance)


def run_log_dynamic(
    model: DynamicModel,
    references: list[Any],
    rig: Any,
    options: CompensateOptions,
    *,
    baseline: str | None = "linear",
    seed: int | None = None,
    provenance: dict[str, Any] | None = None,
) -> Any:
    """Drive a simulated rig with the compensator of a model with dynamics (:func:`feedforward_dynamic`).

    As :func:`run_log`; the rig may simulate another plant than the model (a compensator runs on any rig with
    the model's names), but its sample rate must be the model's.

    Parameters
    ----------
    model : DynamicModel
        The model.
    references : list of Reference
        The references, at the model's sample rate.
    rig : RigConfig
        The simulated rig to drive.
    options : CompensateOptions
        The compensator.
    baseline : str, optional
        A second compensator to run for comparison; None: none.
    seed : int, optional
        Seed of the rig's randomness; default the rig file's.
    provenance : dict, optional
        Stored in the run log.

    Returns
    -------
    Recording

    Raises
    ------
    InputError
        A rig of other names or another sample rate, or what :func:`feedforward_dynamic` refuses.
    """
    refusal = dynamic_refusal(model)
    if refusal:
        raise InputError(refusal)
    if model.order and not math.isclose(float(rig.sample_rate_hz) * model.sample_time_s, 1.0, rel_tol=1e-9):
        raise InputError(f"the rig samples at {float(rig.sample_rate_hz):g} Hz, the model's dynamics at "
                         f"{1.0 / model.sample_time_s:g} Hz: the commands would be played at another rate")
    runs = [(options.compensator, options)]
    if baseline and baseline != options.compensator:
        runs.append((baseline, CompensateOptions(**{**options.__dict__, "compensator": baseline, "effects": ()})))

    def compute(ref: Any, opts: CompensateOptions) -> tuple[Command, dict[str, Any]]:
        return feedforward_dynamic(model, ref.t, ref.R, opts), {}

    return _drive(model.inputs, model.outputs, references, rig, runs, compute, seed=seed, provenance=provenance)


def _drive(inputs: tuple[str, ...], outputs: tuple[str, ...], references: list[Any], rig: Any,
           runs: list[tuple[str, CompensateOptions]], compute: Any, *, seed: int | None,
           provenance: dict[str, Any] | None) -> Any:
    """The run log of :func:`run_log` and :func:`run_log_dynamic`: each reference and run on the rig.

    ``compute(ref, opts)`` gives the :class:`Command` and what to add to its experiment's ``info``."""
    from .characterize import experiment_rng
    from .formats.recording import Experiment, Recording
    from .rig import SimulatedRig

    plant = SimulatedRig(rig)
    if plant.outputs != outputs or plant.inputs != inputs:
        raise InputError(
            f"the rig has inputs {list(plant.inputs)} / outputs {list(plant.outputs)}, the parameters "
            f"{list(inputs)} / {list(outputs)}"
        )
    seed = rig.seed if seed is None else int(seed)
    chosen = runs[0][0]
    exps = []
    for ref in references:
        for label, opts in runs:
            cmd, extra = compute(ref, opts)
            name = ref.name if label == chosen else f"{ref.name}.{label}"
            measured = plant.run(cmd.t, cmd.U, rng=experiment_rng(seed, name))
            info = cmd.info | {"reference": ref.name, "description": ref.description,
                               "n_saturated": cmd.n_saturated, "n_unconverged": cmd.n_unconverged,
                               "mean_iterations": cmd.mean_iterations} | extra
            moved = tuple(x for x, ptp in zip(inputs, np.ptp(cmd.U, axis=0)) if ptp > 0)
            exps.append(Experiment(name, cmd.t, measured.U, measured.Y, excited=moved, kind="run", info=info,
                                   R=cmd.R))
    return Recording(inputs, outputs, tuple(exps), source="simulated", seed=seed,
                     provenance=provenance or {}, rig_config=rig.text)


def classical_if_no_effects(compensator: str, effects: tuple[dict[str, Any], ...], stage: str | None
                            ) -> tuple[str, str | None]:
    """The compensator to use for a parameter file, and a note when it differs from the one asked for.

    A parameter file written by diagnose with no effect found is the classical model: ``augmented``
    then compensates with ``bouc-wen``.

    Parameters
    ----------
    compensator : str
        The compensator asked for (:data:`COMPENSATORS`).
    effects : tuple of dict
        The parameter file's effects.
    stage : str or None
        The stage that wrote the parameter file (its provenance).

    Returns
    -------
    (str, str or None)
        The compensator and a note for the user (None when unchanged).
    """
    if compensator == "augmented" and not effects and stage == "diagnose":
        return "bouc-wen", "carries no diagnosed effect; compensating with the classical Bouc-Wen model"
    return compensator, None


def command_recording(params: BoucWenParams | DynamicModel, name: str, cmd: Command, provenance: dict[str, Any]
                      ) -> Any:
    """Commands computed for a real rig as a recording (source ``command``; its ``Y`` is the model's prediction).

    Parameters
    ----------
    params : BoucWenParams or DynamicModel
        The model the commands were computed with (names of inputs and outputs).
    name : str
        The reference's name (the experiment's name).
    cmd : Command
        The result of :func:`feedforward`.
    provenance : dict
        Stored in the recording.

    Returns
    -------
    Recording
        One experiment with ``U`` the commands (V), ``Y`` the predicted outputs (µm) and ``R`` the reference (µm).
    """
    from .formats.recording import Experiment, Recording

    exp = Experiment(name, cmd.t, cmd.U, cmd.Y_model, kind="command", R=cmd.R,
                     info=cmd.info | {"n_saturated": cmd.n_saturated, "y": "model prediction"})
    return Recording(params.inputs, params.outputs, (exp,), source="command", provenance=provenance)
