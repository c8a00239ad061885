"""The ``mbwpipe`` command line: a thin typer layer over the library.

Each command loads its inputs, makes one library call, writes its output
atomically and prints one summary line.  Every expected failure
(:class:`mbwpipe.errors.MbwpipeError`) becomes a one-line message on stderr
and a non-zero exit code; heavy modules are imported inside the commands so
that ``mbwpipe --help`` stays fast.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from . import __version__
from .errors import InputError, MbwpipeError

app = typer.Typer(
    name="mbwpipe",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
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


def _fail(command: str, message: str, code: int) -> None:
    typer.echo(f"mbwpipe {command}: error: {message}", err=True)
    raise typer.Exit(code)


def _guard(command: str) -> Callable[[F], F]:
    """Map expected errors of a command to one line on stderr and an exit code."""

    def deco(fn: F) -> F:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            try:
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


def _say(quiet: bool) -> Callable[[str], None]:
    if quiet:
        return lambda _msg: None
    return lambda msg: typer.echo(f"  {msg}", err=True)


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


@app.command()
@_guard("characterize")
def characterize(
    output: Annotated[Path, typer.Option("--output", "-o", help="Recording to write (.mcap).")],
    rig: Annotated[
        str, typer.Option("--rig", help="Rig file (TOML) or built-in rig name (pt230_94, pt230_94_ideal).")
    ] = "pt230_94",
    suite: Annotated[str, typer.Option("--suite", help="Protocol suite (see mbwpipe.protocols).")] = "paper",
    seed: Annotated[int | None, typer.Option("--seed", help="Seed of noise and effects (default: the rig's).")] = None,
    amplitude: Annotated[float, typer.Option("--amplitude", help="Peak voltage of the major loops, V.")] = 200.0,
    quiet: Quiet = False,
) -> None:
    """Run the characterisation protocol on a simulated rig and write a recording."""
    from .characterize import characterize as run
    from .formats.recording import write_recording
    from .formats.rig import load_rig

    config = load_rig(rig)
    rec = run(config, suite=suite, seed=seed, amplitude_v=amplitude, progress=_say(quiet))
    write_recording(output, rec)
    typer.echo(f"{output}: {len(rec.experiments)} experiments, {rec.n_samples} samples, rig {config.name}, seed {rec.seed}")


@app.command()
@_guard("ingest")
def ingest(
    files: Annotated[list[Path], typer.Argument(help="Lab exports, one experiment each (.csv, .mat, .npz, .npy).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Recording to write (.mcap).")],
    rename: Annotated[
        list[str] | None, typer.Option("--map", help="Rename a column: OLD=NEW (e.g. Ux=u_x, time=t). Repeatable.")
    ] = None,
    input_unit: Annotated[str, typer.Option("--input-unit", help="Unit of the input columns: V, mV, kV.")] = "V",
    output_unit: Annotated[
        str, typer.Option("--output-unit", help="Unit of the output columns: um, nm, mm, m.")
    ] = "um",
    sample_rate: Annotated[
        float | None, typer.Option("--sample-rate", help="Sample rate, Hz, for files without a time column.")
    ] = None,
    columns: Annotated[
        str | None, typer.Option("--columns", help="Column names of a plain 2-D .npy array, comma separated.")
    ] = None,
    quiet: Quiet = False,
) -> None:
    """Convert lab exports into a recording."""
    from .formats.lab import LabOptions
    from .formats.recording import write_recording
    from .ingest import ingest as run

    mapping = {}
    for item in rename or []:
        old, sep, new = item.partition("=")
        if not sep or not old.strip() or not new.strip():
            raise InputError(f"--map takes OLD=NEW, got {item!r}")
        mapping[old.strip()] = new.strip()
    _distinct_output(output, *files)
    opts = LabOptions(rename=mapping, input_unit=input_unit, output_unit=output_unit,
                      sample_rate_hz=sample_rate, columns=_csv(columns))
    rec = run(files, opts)
    write_recording(output, rec)
    typer.echo(f"{output}: {len(rec.experiments)} experiments, {rec.n_inputs} inputs x {rec.n_outputs} outputs, "
               f"{rec.n_samples} samples")


@app.command()
@_guard("identify")
def identify(
    recording: Annotated[Path, typer.Argument(help="Recording (.mcap) from characterize or ingest.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Parameter file to write (.json).")],
    method: Annotated[str, typer.Option("--method", help="auto, staged (paper Sec. IV) or joint.")] = "auto",
    experiments: Annotated[
        str | None, typer.Option("--experiments", help="Experiments to use, comma separated (default all).")
    ] = None,
    inputs: Annotated[str | None, typer.Option("--inputs", help="Identify on these inputs only (comma list).")] = None,
    outputs: Annotated[
        str | None, typer.Option("--outputs", help="Identify on these outputs only (comma list).")
    ] = None,
    decimate: Annotated[float, typer.Option("--decimate", help="Path step of the fit data, V (0: all samples).")] = 1.0,
    offsets: Annotated[
        bool, typer.Option("--offsets/--no-offsets", help="Treat a constant sensor offset per experiment as nuisance.")
    ] = True,
    max_nfev: Annotated[int, typer.Option("--max-nfev", help="Evaluation budget of each nonlinear fit.")] = 2000,
    quiet: Quiet = False,
) -> None:
    """Identify the multivariable Bouc-Wen model (D, A, B, Gamma) from a recording."""
    from ._io import sha256_file
    from .formats.params import ParamsFile, save_params
    from .formats.recording import read_recording
    from .identify import IdentifyOptions
    from .identify import identify as run

    _distinct_output(output, recording)
    rec = read_recording(recording)
    if inputs or outputs:
        rec = rec.select(_csv(inputs), _csv(outputs))
    opts = IdentifyOptions(method=method, experiments=_csv(experiments), decimate_v=decimate, offsets=offsets,
                           max_nfev=max_nfev)
    res = run(rec, opts, progress=_say(quiet))
    provenance = {
        "stage": "identify",
        "mbwpipe_version": __version__,
        "recording": recording.name,
        "recording_sha256": sha256_file(recording),
        "recording_source": rec.source,
        "experiments_used": sorted({e for s in res.stages for e in s.get("experiments", [])}),
        "options": {"method": method, "experiments": opts.experiments, "inputs": rec.inputs, "outputs": rec.outputs,
                    "decimate_v": decimate, "offsets": offsets, "max_nfev": max_nfev},
        "stages": res.stages,
    }
    save_params(output, ParamsFile(res.params, fit=res.fit, identifiability=res.identifiability,
                                   provenance=provenance))
    worst = res.fit["worst_transfer_rms_pct"]
    worst_txt = f", worst transfer RMS {worst:.3g} % of range" if worst is not None else ""
    typer.echo(f"{output}: {res.params.n_outputs}x{res.params.n_inputs} model, {res.identifiability['method']}, "
               f"rank {res.identifiability['rank']}/{res.identifiability['n_parameters']}{worst_txt}")
