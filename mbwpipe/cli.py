"""The ``mbwpipe`` command line: a thin typer layer over the library.

Each command loads its inputs, makes one library call, writes its output
atomically and prints one summary line.  Every expected failure
(:class:`mbwpipe.errors.MbwpipeError`) becomes a one-line message on stderr
and a non-zero exit code; heavy modules are imported inside the commands so
that ``mbwpipe --help`` stays fast.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from typer import _click  # typer's own copy of Click (typer >= 0.26 does not import click)
from typer.core import TyperGroup, TyperOption

from . import _threads

from ._choices import ArraySplit, BaselineName, Campaign, CompensatorName, InitialState, LoopName, Method, OnSaturation, SolverName, Structure, DiagnoseStructure
from ._progress import Reporter
from ._version import __version__
from .errors import InputError, MbwpipeError


class _OneLineErrors(TyperGroup):
    """Usage errors (an unknown option, a bad value) as one line on stderr and exit code 2, like the library's."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, windows_expand_args: bool = True, **extra: Any) -> Any:
        help_text = self._command_help(list(sys.argv[1:] if args is None else args), prog_name)
        if help_text is not None:
            typer.echo(help_text)
            if standalone_mode:
                sys.exit(0)
            return 0
        try:
            rv = super().main(args=args, prog_name=prog_name, complete_var=complete_var, standalone_mode=False,
                              windows_expand_args=windows_expand_args, **extra)
        except _click.exceptions.NoArgsIsHelpError as exc:
            exc.show()
            code = exc.exit_code
        except _click.exceptions.UsageError as exc:
            where = exc.ctx.command_path if exc.ctx is not None else "mbwpipe"
            typer.echo(f"{where}: error: {exc.format_message()} (see {where} --help)", err=True)
            code = exc.exit_code
        except _click.exceptions.ClickException as exc:
            typer.echo(f"mbwpipe: error: {exc.format_message()}", err=True)
            code = exc.exit_code
        except typer.Abort:
            typer.echo("mbwpipe: aborted", err=True)
            code = 1
        else:
            if not standalone_mode:
                return rv
            code = rv if isinstance(rv, int) else 0
        if standalone_mode:
            sys.exit(code)
        raise typer.Exit(code)

    def _command_help(self, args: list[str], prog_name: str | None) -> str | None:
        """The help of ``mbwpipe COMMAND ... --help``, formatted without parsing the command line.

        Parsing first validates the command's arguments, for which typer builds pydantic validators: 0.3-0.6 s
        of imports only to print text.  None where ``--help`` is not a help request (another option's value,
        after ``--``, or no such command): the normal path then handles it."""
        if not args or args[0].startswith("-") or "--help" not in args:
            return None
        root = _click.Context(self, info_name=prog_name or "mbwpipe")
        cmd = self.get_command(root, args[0])
        if cmd is None:
            return None
        takes_value = {opt for p in cmd.params if isinstance(p, TyperOption) and not p.is_flag for opt in p.opts}
        for prev, tok in zip(args[:-1], args[1:]):
            if tok == "--":
                return None
            if tok == "--help":
                if prev in takes_value:
                    return None
                return cmd.get_help(_click.Context(cmd, info_name=args[0], parent=root))
        return None



app = typer.Typer(
    cls=_OneLineErrors,
    name="mbwpipe",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help: rich's formatter costs 0.5 s of imports, and `--help` must answer at once
    help="Multivariable Bouc-Wen hysteresis pipeline for multi-axis piezo actuators "
    "(Habineza, Rakotondrabe, Le Gorrec, IEEE TCST 2015).",
)

F = TypeVar("F", bound=Callable[..., Any])


def _version(value: bool) -> None:
    if value:
        typer.echo(f"mbwpipe {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """mbwpipe: characterize -> identify (-> compensate -> evaluate), ingest for lab data."""


#: Library options named in library messages, as the command line spells them.
_OPTION_SPELLING = {"pinv=True": "--pinv", "initial_state='fit'": "--initial-state fit",
                    "initial_state='rest'": "--initial-state rest"}


def _spelt(message: str) -> str:
    """A library message with its option names as the command line spells them."""
    for library, flag in _OPTION_SPELLING.items():
        message = message.replace(library, flag)
    return message


def _fail(command: str, message: str, code: int) -> None:
    typer.echo(f"mbwpipe {command}: error: {_spelt(message)}", err=True)
    raise typer.Exit(code)


def _guard(command: str) -> Callable[[F], F]:
    """Map expected errors of a command to one line on stderr and an exit code."""

    def deco(fn: F) -> F:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            try:
                _threads.workers(1)  # a bad MBWPIPE_THREADS is refused before any work, not at the first pool
                return fn(*args, **kwargs)
            except MbwpipeError as exc:
                _fail(command, str(exc), exc.exit_code)
            except (PermissionError, IsADirectoryError, NotADirectoryError) as exc:
                _fail(command, f"{exc.strerror}: {exc.filename}", 5)
            except MemoryError:
                _fail(command, "out of memory", 6)
            except KeyboardInterrupt:
                _fail(command, "interrupted", 130)

        return wrapper  # type: ignore[return-value]

    return deco


def _distinct_output(output: Path, *inputs: Path) -> None:
    for p in inputs:
        if p.exists() and output.exists() and os.path.samefile(p, output):
            raise InputError(f"output {output} is also an input: choose another output path")


def _csv(value: str | None) -> tuple[str, ...] | None:
    if value is None:
        return None
    items = tuple(x.strip() for x in value.split(",") if x.strip())
    if not items:
        raise InputError("an empty list was given")
    return items


Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress messages.")]
Rrd = Annotated[Path | None, typer.Option("--rrd", help="Also write the recording as an .rrd for the rerun viewer.")]
Scheduler = Annotated[str | None, typer.Option("--scheduler", help="Run on the Dask cluster of this scheduler "
                                               "(tcp://HOST:8786; needs mbwpipe[cluster]) instead of local "
                                               "processes; --jobs is then ignored.")]


def _write_with_rrd(output: Path, rrd: Path | None, rec: Any, *, progress: Reporter | None = None) -> None:
    """Write a recording and, if asked, its .rrd; a failure leaves neither."""
    from .formats.recording import write_recording

    if rrd is not None:
        from .view import write_rrd

        _distinct_output(rrd, output)
        write_rrd(rrd, rec, name=output.stem, progress=progress)
    try:
        write_recording(output, rec)
    except BaseException:
        if rrd is not None and rrd.exists():
            rrd.unlink()
        raise


@app.command()
@_guard("characterize")
def characterize(
    output: Annotated[Path, typer.Option("--output", "-o", help="Recording to write (.mcap).")],
    rig: Annotated[
        str, typer.Option("--rig", help="Rig file (TOML) or built-in rig: pt230_94 (realistic), pt230_94_noise, pt230_94_ideal.")
    ] = "pt230_94",
    suite: Annotated[str, typer.Option("--suite", help="Protocol suite: paper, standard, multisine, "
                                         "orthogonal_multisine or unipolar (mbwpipe.protocols).")] = "paper",
    seed: Annotated[int | None, typer.Option("--seed", help="Seed of noise and effects (default: the rig's).")] = None,
    amplitude: Annotated[float, typer.Option("--amplitude", help="Peak voltage of the major loops, V "
                                             "(orthogonal_multisine: RMS levels 0.05, 0.1, 0.2 of it).")] = 200.0,
    rrd: Rrd = None,
    quiet: Quiet = False,
) -> None:
    """Run the characterisation protocol on a simulated rig and write a recording."""
    from .characterize import characterize as run
    from .formats.rig import load_rig

    config = load_rig(rig)
    with Reporter(quiet=quiet) as say:
        rec = run(config, suite=suite, seed=seed, amplitude_v=amplitude, progress=say)
        _write_with_rrd(output, rrd, rec, progress=say)
    typer.echo(f"{output}: {len(rec.experiments)} experiments, {rec.n_samples} samples, rig {config.name}, seed {rec.seed}")


@app.command()
@_guard("ingest")
def ingest(
    output: Annotated[Path, typer.Option("--output", "-o", help="Recording to write (.mcap).")],
    files: Annotated[list[Path] | None, typer.Argument(
        help="Lab exports, one experiment each (.csv, .mat, .npz, .npy); or none, with --arrays.")] = None,
    rename: Annotated[
        list[str] | None, typer.Option("--map", help="Rename a column: OLD=NEW (e.g. Ux=u_x, time=t; u_u1=u_x for "
                                       "--arrays). Repeatable.")
    ] = None,
    input_unit: Annotated[str, typer.Option("--input-unit", help="Unit of the input columns: V, mV, kV.")
                          ] = "V",
    output_unit: Annotated[str, typer.Option("--output-unit", help="Unit of the output columns: um, nm, mm, m.")
                           ] = "um",
    sample_rate: Annotated[
        float | None, typer.Option("--sample-rate", help="Sample rate, Hz, for files without a time column and "
                                   "for --arrays.")
    ] = None,
    columns: Annotated[
        str | None, typer.Option("--columns", help="Column names of a plain 2-D .npy array, comma separated.")
    ] = None,
    arrays: Annotated[
        list[str] | None, typer.Option("--arrays", metavar="U.npy,Y.npy", help="A pair of periodic multisine arrays "
                                       "of shape (N samples a period, channel, realisation, period): inputs and "
                                       "outputs, comma separated. Repeatable; the pairs go into the recording in "
                                       "the order given. Needs --sample-rate.")
    ] = None,
    split: Annotated[ArraySplit, typer.Option("--split", help="What one experiment of --arrays is: realisation (its "
                                              "periods back to back, N x periods samples) or period (N samples).")
                     ] = "realisation",
    period: Annotated[
        int | None, typer.Option("--period", min=0, help="Samples of one period of every experiment (0: not "
                                 "periodic). Default: detected from the inputs (--arrays: N).")
    ] = None,
    rrd: Rrd = None,
    quiet: Quiet = False,
) -> None:
    """Convert lab exports into a recording."""
    from .formats.lab import LabOptions
    from .ingest import ingest as run
    from .ingest import ingest_arrays

    if files and arrays:
        raise InputError("give lab files or --arrays pairs, not both")
    if not files and not arrays:
        raise InputError("no input files given: lab files, or --arrays U.npy,Y.npy pairs")
    mapping = {}
    for item in rename or []:
        old, sep, new = item.partition("=")
        if not sep or not old.strip() or not new.strip():
            raise InputError(f"--map takes OLD=NEW, got {item!r}")
        mapping[old.strip()] = new.strip()
    pairs = []
    for item in arrays or []:
        pair = [x.strip() for x in item.split(",")]
        if len(pair) != 2 or not all(pair):
            raise InputError(f"--arrays takes U.npy,Y.npy (two files, comma separated), got {item!r}")
        pairs.append((Path(pair[0]), Path(pair[1])))
    _distinct_output(output, *(files or []), *(p for pair in pairs for p in pair))
    opts = LabOptions(rename=mapping, input_unit=input_unit, output_unit=output_unit,
                      sample_rate_hz=sample_rate, columns=_csv(columns))
    rec = ingest_arrays(pairs, opts, split=split, period=period) if pairs else run(files or [], opts, period=period)
    _write_with_rrd(output, rrd, rec)
    typer.echo(f"{output}: {len(rec.experiments)} experiments, {rec.n_inputs} inputs x {rec.n_outputs} outputs, "
               f"{rec.n_samples} samples, {_periods_text(rec)}")


def _periods_text(rec: Any) -> str:
    """The periods of a recording's experiments, for a summary line."""
    found = [e.period_samples for e in rec.experiments if e.period_samples]
    if not found:
        return "not periodic"
    values = ", ".join(str(p) for p in sorted(set(found)))
    return (f"period{'s' if len(set(found)) > 1 else ''} {values} samples "
            f"({len(found)} of {len(rec.experiments)} experiments)")


@app.command()
@_guard("identify")
def identify(
    recording: Annotated[Path, typer.Argument(help="Recording (.mcap) from characterize or ingest.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Parameter file to write (.json).")],
    method: Annotated[Method, typer.Option("--method", help="staged (paper Sec. IV), joint, or auto (staged when "
                                           "one-input experiments exist).")] = "auto",
    experiments: Annotated[
        str | None, typer.Option("--experiments", help="Experiments to use, comma separated (default all).")
    ] = None,
    inputs: Annotated[str | None, typer.Option("--inputs", help="Identify on these inputs only (comma list).")] = None,
    outputs: Annotated[
        str | None, typer.Option("--outputs", help="Identify on these outputs only (comma list).")
    ] = None,
    decimate: Annotated[
        float, typer.Option("--decimate", help="Path step of the fit data, fraction of each input's range (0: all samples).")
    ] = 0.005,
    offsets: Annotated[
        bool, typer.Option("--offsets/--no-offsets", help="Treat a constant sensor offset per experiment as nuisance.")
    ] = True,
    initial_state: Annotated[InitialState, typer.Option("--initial-state", help="zero (h = 0 at each record's start), rest (h = 0 at 0 V before "
                          "it: the record starts with a command step from rest), fit (a parameter per record; unknown "
                          "history) or auto (zero for simulated recordings; for lab ones rest unless the records reject it, "
                          "then fit).")
    ] = "auto",
    max_nfev: Annotated[int, typer.Option("--max-nfev", help="Evaluation budget of each nonlinear fit.")] = 2000,
    max_seconds: Annotated[
        float | None, typer.Option("--max-seconds", help="Wall-clock budget, s: fits stop at their best point then "
                                            "(default: none for the static model, 600 s with dynamics).")
    ] = None,
    solver: Annotated[SolverName, typer.Option("--solver", help="lm (own Levenberg-Marquardt) or trf (scipy).")
                      ] = "lm",
    structure: Annotated[Structure, typer.Option("--structure", help="static (the paper's model), cascade "
                         "(hysteresis, then linear dynamics), feedback (hysteresis inside the dynamics' loop), or "
                         "auto (static unless it explains less than 90 % of some output's variance and the "
                         "recording has periodic multisines: then the dynamic structure that predicts held-out "
                         "records best).")] = "auto",
    order: Annotated[int | None, typer.Option("--order", min=1, max=200, help="States of the linear dynamics "
                     "(default: chosen on held-out training records).")] = None,
    quiet: Quiet = False,
) -> None:
    """Identify the Bouc-Wen model (D, A, B, Gamma) of a recording, with linear dynamics where the data need them."""
    from .formats.params import save_params
    from .formats.recording import read_recording
    from .identify import IdentifyOptions, parameter_file, share_pct
    from .identify import identify as run

    _distinct_output(output, recording)
    rec = read_recording(recording)
    if inputs or outputs:
        rec = rec.select(_csv(inputs), _csv(outputs))
    opts = IdentifyOptions(method=method, experiments=_csv(experiments), decimate=decimate, offsets=offsets,
                           initial_state=initial_state, max_nfev=max_nfev, max_seconds=max_seconds,
                           solver=solver, structure=structure, order=order)
    with Reporter(quiet=quiet) as say:
        res = run(rec, opts, progress=say)
    save_params(output, parameter_file(res, rec, opts, recording_file=recording))
    if res.dynamics is not None:
        for warning in res.fit["warnings"]:
            typer.echo(f"mbwpipe identify: warning: {_spelt(warning)}", err=True)
        explained = ", ".join(f"{out} {share_pct(v)} %" for out, v in res.explained.items() if v is not None)
        val = res.stages[0]["validation_um"].get(res.dynamics.structure, {})
        val_txt = (", held-out RMS " + ", ".join(f"{v:.4g}" for v in val.values()) + " µm per level") if val else ""
        typer.echo(f"{output}: {res.dynamics.n_outputs}x{res.dynamics.n_inputs} {res.dynamics.structure} model, "
                   f"order {res.dynamics.order}, variance explained {explained}{val_txt}")
        return
    tr = res.fit["transfers"]
    direct = [tr[key]["rms_pct"] for key in res.fit["direct_transfers"] if key in tr and tr[key]["rms_pct"]]
    worst_um = max((v["rms_um"] for v in tr.values()), default=None)
    shares = [f"{out} {share_pct(v)} %" for out, v in res.explained.items() if v is not None]
    worst_txt = (f", direct transfers RMS <= {max(direct):.3g} % of range" if direct else "") + (
        f", every transfer RMS <= {worst_um:.3g} µm" if worst_um is not None else "") + (
        f", variance explained {', '.join(shares)}" if shares else "")
    for warning in res.fit["warnings"]:
        typer.echo(f"mbwpipe identify: warning: {_spelt(warning)}", err=True)
    typer.echo(f"{output}: {res.params.n_outputs}x{res.params.n_inputs} model, {res.identifiability['method']}, "
               f"rank {res.identifiability['rank']}/{res.identifiability['n_parameters']}{worst_txt}")


@app.command()
@_guard("predict")
def predict(
    recording: Annotated[Path, typer.Argument(help="Recording (.mcap) whose inputs (V) to predict for; its "
                                              "measured outputs (µm) score the prediction.")],
    params_file: Annotated[Path, typer.Option("--params", help="The model (.json): static, or with linear "
                                              "dynamics (its sample time must be the recording's).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Prediction to write (.mcap, source model).")],
    csv: Annotated[Path | None, typer.Option("--csv", help="Also write each experiment as DIR/<experiment>.csv "
                                             "(t in s, u_<input> in V, y_<output> in µm), as ingest reads it.")
                   ] = None,
    initial_samples: Annotated[int | None, typer.Option(
        "--initial-samples", help="Estimate each experiment's initial state from its first N measured samples "
                                  "(nothing else of the measured output is used); the error is scored after "
                                  "them.")] = None,
    periodic: Annotated[bool, typer.Option("--periodic", help="Each experiment is one period of a periodic "
                                           "input: predict the periodic steady state (refined by "
                                           "--initial-samples). Default: from rest.")] = False,
    quiet: Quiet = False,
) -> None:
    """The model's outputs for a recording's inputs, and their RMS error against the measured outputs."""
    from ._io import atomic_path, file_provenance, write_all_atomic
    from .formats.lab import lab_csv_path, recording_csvs
    from .formats.params import read_params_file
    from .formats.recording import read_recording, write_recording
    from .predict import check
    from .predict import predict as run

    _distinct_output(output, recording, params_file)
    if csv is not None and csv.exists() and not csv.is_dir():
        raise InputError(f"--csv needs a directory; {csv} is a file")
    rec = read_recording(recording)
    model = read_params_file(params_file).model
    check(rec, model, initial_samples=initial_samples, periodic=periodic)
    csv_paths = [lab_csv_path(csv, e.name) for e in rec.experiments] if csv is not None else []
    for path in csv_paths:
        _distinct_output(path, recording, params_file)
    if output.resolve() in {path.resolve() for path in csv_paths}:
        raise InputError(f"--output {output} is also one of the --csv files")
    with Reporter(quiet=quiet) as say:
        say(f"{len(rec.experiments)} experiments, {model.structure} model of order {model.order}"
            + (", periodic" if periodic else "") + (f", state from {initial_samples} samples" if initial_samples
                                                    else ""))
        res = run(rec, model, initial_samples=initial_samples, periodic=periodic)
    pred = dataclasses.replace(res.recording, provenance=res.recording.provenance
                               | file_provenance(recording=recording, params=params_file))
    files = recording_csvs(pred, csv) if csv is not None else []
    with atomic_path(output) as tmp:  # the recording and the CSV files together or not at all
        write_recording(tmp, pred)
        write_all_atomic(files)
    scored = f"samples {initial_samples} on" if initial_samples else "all samples"
    per = ", ".join(f"{name} {rms:.4g} µm (mean error {mean:+.4g} µm)"
                    for name, rms, mean in zip(pred.outputs, res.mean_rms_um, res.mean_error_um))
    typer.echo(f"{output}: {len(pred.experiments)} experiments predicted" + (f", and {csv}/*.csv" if csv else "")
               + f"; RMS error over {scored}, averaged over the experiments: {per}"
               + (f"; over the outputs {res.overall_rms_um:.4g} µm" if len(pred.outputs) > 1 else ""))


@app.command()
@_guard("compensate")
def compensate(
    params_file: Annotated[Path, typer.Argument(metavar="PARAMS", help="Parameter file (.json) from identify.")],
    reference: Annotated[
        list[str] | None,
        typer.Option("--reference", "-r", help="paper (triangles + lissajous), triangles, lissajous, fast (100 Hz "
                     "Lissajous, 25 Hz raster line), or a CSV file (t, y_<output> in µm). Repeatable."),
    ] = None,
    output: Annotated[Path | None, typer.Option("--output", "-o", help="Run log to write (.mcap).")] = None,
    export: Annotated[
        Path | None, typer.Option("--export", help="Write the commands for a real rig instead (.csv or .mcap); "
                                  "nothing is simulated.")
    ] = None,
    export_c: Annotated[
        Path | None, typer.Option("--export-c", help="Write the compensator as C99 source for a real-time target "
                                  "(DIR/mbw_compensator.h, .c); no reference is used.")
    ] = None,
    sample_rate: Annotated[float | None, typer.Option("--sample-rate", help="Sample rate of the C export, Hz "
                                                      "(default: 10000).")] = None,
    rig: Annotated[str, typer.Option("--rig", help="Rig to drive (TOML or built-in name).")] = "pt230_94",
    compensator: Annotated[CompensatorName, typer.Option("--compensator", help="bouc-wen (Eq. 17-18), augmented (with "
                                                     "the effects of a diagnosed parameter file), linear or "
                                                     "inverse-d.")] = "bouc-wen",
    baseline: Annotated[BaselineName, typer.Option("--baseline", help="Also run this baseline (or none).")
                        ] = "linear",
    loop: Annotated[LoopName, typer.Option("--loop", help="Close U -> H(U) -> U exactly, or with the previous state.")
                    ] = "exact",
    pinv: Annotated[bool, typer.Option("--pinv", help="Use D^+ even for a square D (e.g. a singular one).")] = False,
    gain: Annotated[
        str | None, typer.Option("--gain", help="Gains of the linear baseline, µm/V, comma list (default: the "
                                 "secant gain of the ±200 V loop; the paper's Fig. 10 uses 0.1333 = 20/150).")
    ] = None,
    limit: Annotated[float | None, typer.Option("--limit", help="Amplifier limit, V (default: the rig's, "
                                                "or 250 V for --export).")] = None,
    on_saturation: Annotated[OnSaturation, typer.Option("--on-saturation", help="warn (clamp and go on) or stop.")
                             ] = "warn",
    seed: Annotated[int | None, typer.Option("--seed", help="Seed of the rig's noise (default: the rig's).")
                    ] = None,
    rrd: Rrd = None,
    quiet: Quiet = False,
) -> None:
    """Feedforward-compensate a reference with the identified model; run it on a rig or export the commands."""
    from ._io import file_provenance
    from .compensate import (CompensateOptions, classical_if_no_effects, command_recording, dynamic_refusal,
                             feedforward, feedforward_dynamic, run_log, run_log_dynamic)
    from .formats.params import read_params_file
    from .formats.recording import write_recording
    from .formats.reference import write_command_csv
    from .formats.rig import DEFAULT_LIMIT_V, DEFAULT_SAMPLE_RATE_HZ, load_rig
    from .references import BUILTIN, resolve

    if sum(x is not None for x in (output, export, export_c)) != 1:
        raise InputError("give exactly one of --output RUN.mcap (simulate on a rig), --export CMD.csv|.mcap "
                         "(commands for a reference) or --export-c DIR (the compensator as C)")
    if export_c is not None:
        _export_c(params_file, export_c, compensator=compensator, loop=loop, pinv=pinv, limit=limit,
                  sample_rate=sample_rate, reference=reference)
        return
    target = output if output is not None else export
    assert target is not None
    items = reference or ["paper"]
    _distinct_output(target, params_file, *(Path(r) for r in items if r not in BUILTIN))
    doc = read_params_file(params_file)
    model = doc.model
    refusal = dynamic_refusal(model)
    if refusal:
        raise InputError(f"{params_file}: {refusal}")
    dynamic = model.order > 0
    params = doc.params  # the hysteresis of a model with dynamics: its names are the model's only when static
    config = load_rig(rig) if export is None else None
    if dynamic and config is not None and not math.isclose(config.sample_rate_hz * model.sample_time_s, 1.0,
                                                            rel_tol=1e-9):
        raise InputError(f"rig {config.name} samples at {config.sample_rate_hz:g} Hz, the model's dynamics at "
                         f"{1.0 / model.sample_time_s:g} Hz: the commands would be played at another rate")
    rate = (config.sample_rate_hz if config is not None else
            1.0 / model.sample_time_s if dynamic else DEFAULT_SAMPLE_RATE_HZ)
    refs = resolve(items, model if dynamic else params, rate_hz=rate)
    gains = None if gain is None else tuple(float(g) for g in _csv(gain) or ())
    lim: float | tuple[float, ...] = (limit if limit is not None else
                                      (tuple(config.limit_v) if config is not None else DEFAULT_LIMIT_V))
    comp, note = classical_if_no_effects(compensator, doc.effects, doc.provenance.get("stage"))
    if note:
        typer.echo(f"mbwpipe compensate: note: {params_file.name} {note}", err=True)
    opts = CompensateOptions(compensator=comp, loop=loop, limit_v=lim, pinv=pinv,
                             linear_gain_um_per_v=gains, effects=doc.effects,
                             stop_on_saturation=on_saturation == "stop")
    provenance = {"stage": "compensate", "mbwpipe_version": __version__, **file_provenance(params=params_file),
                  "references": [r.name for r in refs], "compensator": comp, "loop": loop,
                  "baseline": baseline}
    if export is not None:
        if len(refs) != 1:
            raise InputError(f"--export takes one reference, got {len(refs)} ({', '.join(r.name for r in refs)})")
        cmd = (feedforward_dynamic(model, refs[0].t, refs[0].R, opts) if dynamic else
               feedforward(params, refs[0].t, refs[0].R, opts))
        if export.suffix.lower() == ".mcap":
            write_recording(export, command_recording(model, refs[0].name, cmd, provenance))
        else:
            write_command_csv(export, cmd.t, cmd.U, model.inputs)
        bw = int(cmd.info.get("n_bandwidth_saturated", 0))
        sat = (f", {cmd.n_saturated} samples clamped to the limits" + (
            f" ({bw} of them because the reference asks for more bandwidth than the amplifiers give within "
            "their limits)" if bw else "")) if cmd.n_saturated else ""
        typer.echo(f"{export}: {cmd.U.shape[0]} commands for inputs {', '.join(model.inputs)}{sat}")
        return
    assert config is not None and output is not None
    with Reporter(quiet=quiet) as say:
        say(f"{len(refs)} references on rig {config.name}, compensator {comp}, baseline {baseline}")
        drive = functools.partial(run_log_dynamic, model) if dynamic else functools.partial(run_log, params)
        run = drive(refs, config, opts, baseline=None if baseline == "none" else baseline, seed=seed,
                    provenance=provenance | {"rig": config.name})
        _write_with_rrd(output, rrd, run, progress=say)
    n_sat = sum(int(e.info.get("n_saturated", 0)) for e in run.experiments)
    n_bw = sum(int(e.info.get("n_bandwidth_saturated", 0)) for e in run.experiments)
    typer.echo(f"{output}: {len(run.experiments)} runs, {n_sat} saturated samples"
               + (f" ({n_bw} of them for the amplifiers' bandwidth)" if n_bw else ""))


def _export_c(params_file: Path, directory: Path, *, compensator: str, loop: str, pinv: bool, limit: float | None,
              sample_rate: float | None, reference: list[str] | None) -> None:
    """``compensate --export-c``: the streaming compensator of a parameter file as C99 source."""
    from ._io import file_provenance
    from ._compensator import _limits
    from .compensate import CompensateOptions, classical_if_no_effects, dynamic_refusal
    from .formats.csource import write_c
    from .formats.params import read_params_file
    from .formats.rig import DEFAULT_LIMIT_V, DEFAULT_SAMPLE_RATE_HZ
    from .streaming import layout_for

    if reference:
        raise InputError("--export-c writes the compensator itself; it takes no --reference")
    if compensator not in ("bouc-wen", "augmented"):
        raise InputError(f"--export-c exports the bouc-wen or augmented compensator, not {compensator!r}")
    if directory.exists() and not directory.is_dir():
        raise InputError(f"--export-c needs a directory; {directory} is a file")
    doc = read_params_file(params_file)
    if doc.dynamics is not None:
        refusal = dynamic_refusal(doc.dynamics, "--export-c") or (
            f"a {doc.dynamics.structure} model of order {doc.dynamics.order}: its compensator inverts the dynamics "
            "over the whole reference and is not exported as C by this version; --export CMD.csv writes its "
            "commands for a given reference")
        raise InputError(f"{params_file}: {refusal}")
    comp, note = classical_if_no_effects(compensator, doc.effects, doc.provenance.get("stage"))
    if note:
        typer.echo(f"mbwpipe compensate: note: {params_file.name} {note}", err=True)
    if comp == "augmented" and not doc.effects:
        raise InputError("the augmented compensator needs a parameter file with effects (from mbwpipe diagnose)")
    # for a real rig, as --export: the given rate and limit, else 10 kHz and 250 V (not the simulated rig's,
    # whose inputs need not be the model's)
    rate = sample_rate if sample_rate is not None else DEFAULT_SAMPLE_RATE_HZ
    lim = limit if limit is not None else DEFAULT_LIMIT_V
    opts = CompensateOptions(compensator=comp, loop=loop, limit_v=lim, pinv=pinv)
    params = doc.static_params(params_file, "compensate --export-c")
    layout = layout_for(params, doc.effects if comp == "augmented" else (), sample_rate_hz=float(rate), options=opts)
    prov = {"parameters": params_file.name, "parameters sha256": file_provenance(params=params_file)["params_sha256"],
            "compensator": comp, "loop": loop, "sample rate (Hz)": f"{float(rate):g}",
            "limits (V)": ", ".join(f"{v:g}" for v in _limits(opts, params.n_inputs))}
    header, source = write_c(layout, directory, inputs=params.inputs, outputs=params.outputs, provenance=prov)
    typer.echo(f"{directory}: {header.name}, {source.name} ({comp}, {params.n_outputs}x{params.n_inputs}, "
               f"{float(rate):g} Hz, preview {layout.preview * layout.passes} samples"
               + (", two passes: creep or asymmetry after the modes" if layout.passes == 2 else "") + ")")


@app.command()
@_guard("evaluate")
def evaluate(
    recordings: Annotated[list[Path], typer.Argument(help="Characterisation recordings and/or run logs (.mcap).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Metrics to write (.json).")],
    report: Annotated[Path | None, typer.Option("--report", help="Markdown report to write.")] = None,
    quiet: Quiet = False,
) -> None:
    """Hysteresis and coupling ratios (Table I) and tracking errors of recordings and run logs."""
    from ._io import to_json, write_all_atomic
    from .evaluate import evaluate_read
    from .formats.metrics import metrics_document
    from .formats.recording import read_recording
    from .reports import metrics_report

    for r in recordings:
        _distinct_output(output, r)
        if report is not None:
            _distinct_output(report, r)
    recs = [read_recording(r) for r in recordings]
    m = evaluate_read(recordings, recs)
    text = to_json(metrics_document(m)).encode()
    write_all_atomic([(output, text)] + (metrics_report(m, report, recordings=recs) if report is not None else []))
    parts = []
    if m.before is not None:
        parts.append("before: " + ", ".join(f"h/H {k} {v['ratio_pct']:.1f} %" for k, v in
                                            m.before["hysteresis"].items() if v["ratio_pct"] is not None))
    bw = (m.after or {}).get("bouc-wen")
    if bw:
        parts.append("after: " + ", ".join(f"h/H {k} {v['ratio_pct']:.2f} %" for k, v in bw["hysteresis"].items()
                                           if v["ratio_pct"] is not None))
    typer.echo(f"{output}: " + ("; ".join(parts) if parts else "metrics written"))


@app.command()
@_guard("scenario")
def scenario(
    seed: Annotated[int, typer.Option("--seed", help="Seed of the scenario (effect, axes, magnitude, noise).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Recording to write (.mcap), effect withheld.")],
    truth: Annotated[Path, typer.Option("--truth", help="Sealed truth to write (.json), for a scorer only.")],
    suite: Annotated[str, typer.Option("--suite", help="Protocol suite: paper, standard, multisine or unipolar "
                                         "(mbwpipe.protocols).")] = "standard",
    campaign: Annotated[Campaign, typer.Option("--campaign", help="single (one effect, default forms) or compound "
                                               "(0-3 effects in drawn forms).")] = "single",
    rrd: Rrd = None,
    quiet: Quiet = False,
) -> None:
    """Draw a blind-test rig scenario from a seed: the recording and, apart, its sealed truth."""
    from ._io import atomic_output, to_json
    from .formats.truth import truth_document
    from .scenario import draw_campaign, record

    if output.resolve() == truth.resolve():
        raise InputError("--output and --truth must be different files")
    sc = draw_campaign(seed, campaign)
    rec = record(sc, suite=suite)
    with atomic_output(truth) as fh:
        _write_with_rrd(output, rrd, rec)
        fh.write(to_json(truth_document(sc.truth())).encode())
    typer.echo(f"{output}: scenario {seed}, {len(rec.experiments)} experiments (truth sealed in {truth})")


@app.command()
@_guard("diagnose")
def diagnose(
    recording: Annotated[Path, typer.Argument(help="Recording (.mcap), simulated or ingested.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Diagnosis to write (.json, mbwpipe.gap).")],
    params_file: Annotated[Path | None, typer.Option(
        "--params", help="The identified classical model (.json); without it, a linear core y = D u fitted to "
                         "the recording (for a device identify refuses).")] = None,
    report: Annotated[Path | None, typer.Option("--report", help="Markdown report to write.")] = None,
    augmented: Annotated[
        Path | None, typer.Option("--augmented", help="Augmented parameter file to write (.json).")
    ] = None,
    order: Annotated[int, typer.Option("--order", min=1, help="Periodic multisines: the linear order of the "
                                       "dynamic candidate (identify's default, 28, for a device of many modes).")
                     ] = 8,
    structure: Annotated[DiagnoseStructure, typer.Option(
        "--structure", help="Periodic multisines: the dynamic candidate's structure (both: the better on the "
                            "fit records; about twice as long).")] = "cascade",
    max_seconds: Annotated[float, typer.Option("--max-seconds", min=1.0, help="Periodic multisines: the "
                                               "dynamic candidate's time budget, s (it stops at its best point "
                                               "then, and the diagnosis says so).")] = 120.0,
    quiet: Quiet = False,
) -> None:
    """Where the model misses the data, which unmodelled effect causes it, how far it shrinks once added.

    On periodic multisines, the candidate dynamics is the MIMO dynamic structure; against a model with dynamics
    (from identify) the diagnosis says what remains.
    """
    from ._io import file_provenance, to_json, write_all_atomic
    from .diagnose import Diagnosis, PeriodicOptions, augmented_params_file, diagnose_periodic, linear_core
    from .diagnose.records import LINEAR_CORE
    from .diagnose import diagnose as run
    from .formats.gap import gap_document
    from .formats.params import ParamsFile, params_to_json, read_params_file
    from .formats.recording import read_recording
    from .reports import gap_report

    outs = [p for p in (output, report, augmented) if p is not None]
    if len({p.resolve() for p in outs}) != len(outs):
        raise InputError("--output, --report and --augmented must be different files")
    inputs = [p for p in (recording, params_file) if p is not None]
    for o in outs:
        _distinct_output(o, *inputs)
    rec = read_recording(recording)
    options = PeriodicOptions(order=order, max_seconds=max_seconds,
                              structures=("cascade", "feedback") if structure == "both" else (structure,))
    doc: ParamsFile | None = None
    if params_file is None:
        if not quiet:
            typer.echo(f"  no --params: {LINEAR_CORE}; a hysteresis shows in the remainder (identify gives the "
                       "classical model)", err=True)
        core, provenance = linear_core(rec), file_provenance(recording=recording) | {"core": LINEAR_CORE}
    else:
        doc = read_params_file(params_file)
        core, provenance = doc.params, file_provenance(recording=recording, params=params_file)
    with Reporter(quiet=quiet) as say:
        if doc is not None and doc.dynamics is not None:  # what remains of a dynamic model (periodic data only)
            res = Diagnosis(gap=diagnose_periodic(rec, doc.dynamics, options=options, progress=say)[0],
                            params=doc.params, dynamics=doc.dynamics)
        else:
            res = run(rec, core, periodic=options, progress=say)
    gap = dataclasses.replace(res.gap, provenance=provenance)
    texts = [(output, to_json(gap_document(gap)).encode())]
    if report is not None:
        texts += gap_report(gap, report)
    if augmented is not None:
        aug = augmented_params_file(res, classical=LINEAR_CORE if params_file is None else params_file.name,
                                    recording=recording.name)
        texts.append((augmented, params_to_json(aug).encode()))
    write_all_atomic(texts)
    v = gap.verdict
    o = gap.heldout["overall"]
    found = [f"{e} ({v['forms'][e]})" + (f" on {', '.join(v['effect_axes'][e])}" if v["effect_axes"][e] else "")
             for e in v["effects"] if e in v["forms"]]
    named = "; ".join(found) if found else v["effect"]
    typer.echo(f"{output}: verdict {named}; held-out RMS {o['rms_before_um']:.4f} -> "
               f"{o['rms_after_um']:.4f} µm (shrinkage {100 * o['shrinkage']:.0f} %)")


@app.command()
@_guard("blind")
def blind(
    trials: Annotated[int, typer.Option("--trials", help="Number of scenarios.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Scores and trials to write (.json).")],
    report: Annotated[Path | None, typer.Option("--report", help="Markdown report to write.")] = None,
    start: Annotated[int, typer.Option("--start", help="First scenario seed.")] = 0,
    campaign: Annotated[Campaign, typer.Option("--campaign", help="compound (0-3 effects at once, in forms drawn "
                                               "from several variants) or single (one effect, default forms).")
                        ] = "compound",
    jobs: Annotated[int, typer.Option("--jobs", help="Parallel processes (0: all cores).")] = 0,
    scheduler: Scheduler = None,
    quiet: Quiet = False,
) -> None:
    """Check the diagnosis blind: scenarios with withheld effects, scored against their sealed truth."""
    from ._io import to_json, write_all_atomic
    from .blind import blind as run
    from .formats.blind import blind_document
    from .reports import blind_report

    with Reporter(quiet=quiet) as say:
        res = run(trials, start=start, jobs=jobs, campaign=campaign, scheduler=scheduler, progress=say)
    write_all_atomic([(output, to_json(blind_document(res)).encode())]
                     + (blind_report(res, report) if report is not None else []))
    s = res.score
    med = s["heldout_shrinkage"]["median"]
    ex = s["heldout_excess_shrinkage"]["median"]
    fa = s["false_alarms_on_none"]
    exact = s["exact_set"]
    typer.echo(f"{output}: {s['trials']} trials, exact set named {100 * exact:.0f} %, false alarms on none "
               f"{'-' if fa is None else f'{100 * fa:.0f} %'}, median held-out shrinkage "
               f"{'-' if med is None else f'{100 * med:.0f} %'} (of the excess over the noise "
               f"{'-' if ex is None else f'{100 * ex:.0f} %'})")


@app.command()
@_guard("sweep")
def sweep(
    params_file: Annotated[Path, typer.Argument(metavar="PARAMS", help="Parameter file (.json) from identify: the "
                                                "compensator's model and the centre of the plants.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Figures to write (.json).")],
    report: Annotated[Path | None, typer.Option("--report", help="Markdown report to write.")] = None,
    plants: Annotated[int, typer.Option("--plants", help="Number of perturbed plants.")] = 20,
    spread: Annotated[float, typer.Option("--spread", help="Relative half-width of the uniform perturbation of "
                                          "each entry of D, A, B, Gamma (0.1: ±10 %), in [0, 1).")] = 0.1,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the perturbations.")] = 0,
    rig: Annotated[str | None, typer.Option("--rig", help="Rig around each plant's core (TOML or built-in name; "
                                            "its model is replaced). Default: the bare model, no noise, no "
                                            "effects.")] = None,
    jobs: Annotated[int, typer.Option("--jobs", help="Parallel processes (0: all cores).")] = 0,
    scheduler: Scheduler = None,
    quiet: Quiet = False,
) -> None:
    """Table I after compensation over plants perturbed around a parameter file, its compensator unchanged."""
    from ._io import file_provenance, to_json, write_all_atomic
    from .formats.params import read_params_file
    from .formats.rig import load_rig
    from .formats.sweep import sweep_document
    from .reports import sweep_markdown
    from .sweep import sweep as run

    _distinct_output(output, params_file)
    if report is not None:
        _distinct_output(report, params_file)
    doc = read_params_file(params_file)
    config = load_rig(rig) if rig is not None else None
    with Reporter(quiet=quiet) as say:
        res = run(doc.static_params(params_file, "sweep"), plants=plants, spread=spread, seed=seed, rig=config, jobs=jobs, scheduler=scheduler,
                  provenance={"stage": "sweep", "mbwpipe_version": __version__,
                              **file_provenance(params=params_file)}, progress=say)
    write_all_atomic([(output, to_json(sweep_document(res)).encode())]
                     + ([(report, sweep_markdown(res).encode())] if report is not None else []))
    h = res.summary["hysteresis"]
    typer.echo(f"{output}: {plants} plants at ±{100 * spread:g} %, h/H after compensation, median (5-95 %): "
               + ", ".join(f"{k} {_pct(v['median'])} ({_pct(v['p5'])}-{_pct(v['p95'])})" for k, v in h.items()))


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f} %"


@app.command()
@_guard("view")
def view(
    file: Annotated[Path, typer.Argument(help="A recording or run log (.mcap), or a diagnosis (.json).")],
    output: Annotated[Path | None, typer.Option("--output", "-o", help="The .rrd to write (default: FILE.rrd).")
                      ] = None,
    recording: Annotated[Path | None, typer.Option("--recording", help="For a diagnosis: its recording.")] = None,
    params: Annotated[Path | None, typer.Option("--params", help="For a diagnosis: the classical parameters.")
                      ] = None,
    augmented: Annotated[Path | None, typer.Option("--augmented", help="For a diagnosis: the augmented "
                                                   "parameters (default: without effects).")] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="Open the rerun viewer on the result.")] = False,
    quiet: Quiet = False,
) -> None:
    """Convert a recording, run log or diagnosis to an .rrd for the rerun viewer."""
    from .formats.gap import read_gap
    from .formats.params import read_params_file
    from .formats.recording import read_recording
    from .view import diagnosis_series, write_rrd

    out = output if output is not None else file.with_suffix(".rrd")
    _distinct_output(out, file)
    diag = None
    if file.suffix.lower() == ".json":
        if recording is None or params is None:
            raise InputError("a diagnosis needs --recording REC.mcap and --params PARAMS.json")
        gap = read_gap(file)
        rec = read_recording(recording)
        if (rec.inputs, rec.outputs) != (gap.inputs, gap.outputs):
            raise InputError(f"{file.name} diagnoses inputs {list(gap.inputs)} / outputs {list(gap.outputs)}, "
                             f"{recording.name} has {list(rec.inputs)} / {list(rec.outputs)}")
        classical = read_params_file(params).static_params(params, "view")
        aug = read_params_file(augmented) if augmented is not None else None
        diag = diagnosis_series(rec, classical, aug.params if aug else classical, aug.effects if aug else ())
    else:
        rec = read_recording(file)
    with Reporter(quiet=quiet) as say:
        views = write_rrd(out, rec, name=file.stem, diagnosis=diag, progress=say)
    typer.echo(f"{out}: " + ", ".join(f"{len(v)} {k}" for k, v in views.items() if v))
    if spawn:
        import subprocess
        import sys

        subprocess.Popen([sys.executable, "-m", "rerun", str(out)])
