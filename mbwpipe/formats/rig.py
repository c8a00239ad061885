"""The rig configuration file (TOML): a simulated piezo rig.

Format ``mbwpipe.rig`` version 1::

    format = "mbwpipe.rig"
    version = 1
    name = "pt230.94"
    description = "..."
    seed = 2015                 # default seed of its recordings
    sample_rate_hz = 10000.0
    inputs = ["x", "y", "z"]    # k input names (voltages, V)
    outputs = ["x", "y", "z"]   # n output names (displacements, µm)

    [amplifier]
    limit_v = 250.0             # symmetric limit, or one value per input

    [sensor]
    noise_rms_um = 0.02         # white noise, or one value per output
    quantum_um = 0.0            # quantisation step (0: none)
    bandwidth_hz = 15000.0      # first-order sensor bandwidth (0: none)

    [model]                     # multivariable Bouc-Wen core, n x k each
    D = [[...]]                 # µm/V
    A = [[...]]                 # µm/V
    B = [[...]]                 # 1/V
    Gamma = [[...]]             # 1/V

    [[effects]]                 # optional unmodelled effects, applied in order
    type = "..."                # see mbwpipe.effects.EFFECTS

Built-in rigs live in ``mbwpipe/rigs/`` and are named by their file stem.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._io import check_version
from ..errors import FormatError, InputError
from ..model import BoucWenParams

FORMAT_NAME = "mbwpipe.rig"
FORMAT_VERSION = 1
DEFAULT_RIG = "pt230_94"
DEFAULT_LIMIT_V = 250.0  # amplifier limit when a rig file gives none (and for commands exported without a rig)
DEFAULT_SAMPLE_RATE_HZ = 10_000.0  # sample rate when a rig file gives none (and for references without a rig)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class RigConfig:
    """A parsed, validated rig configuration.

    Parameters
    ----------
    name : str
        The rig's name.
    description : str
        Free text.
    seed : int
        Default seed of its recordings, >= 0.
    sample_rate_hz : float
        Sample rate, Hz.
    params : BoucWenParams
        The Bouc-Wen core (names of the inputs and outputs).
    limit_v : ndarray, shape (k,)
        Symmetric amplifier limits, V.
    noise_rms_um : ndarray, shape (n,)
        Sensor white noise, µm RMS.
    quantum_um : float
        Sensor quantisation step, µm (0: none).
    effects : tuple of dict
        The raw ``[[effects]]`` tables (built by :mod:`mbwpipe.effects`).
    sensor_bandwidth_hz : float
        First-order sensor bandwidth, Hz (0: none).
    text : str
        The file's text (stored in every recording made with it).
    extra : dict
        Further settings; not read from the file (empty after :func:`parse_rig`).
    """

    name: str
    description: str
    seed: int
    sample_rate_hz: float
    params: BoucWenParams
    limit_v: FloatArray
    noise_rms_um: FloatArray
    quantum_um: float
    effects: tuple[dict[str, Any], ...] = ()
    sensor_bandwidth_hz: float = 0.0
    text: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def inputs(self) -> tuple[str, ...]:
        """Names of the k inputs."""
        return self.params.inputs

    @property
    def outputs(self) -> tuple[str, ...]:
        """Names of the n outputs."""
        return self.params.outputs


def bare_rig(params: BoucWenParams, *, name: str, sample_rate_hz: float, limit_v: float,
             description: str = "") -> RigConfig:
    """The plant of a model alone: its core, one limit on every input, no noise, no quantisation, no effects.

    Parameters
    ----------
    params : BoucWenParams
        The core.
    name : str
        The rig's name.
    sample_rate_hz : float
        Sample rate, Hz.
    limit_v : float
        Amplifier limit of every input, V (``inf``: none).
    description : str, optional
        Free text.

    Returns
    -------
    RigConfig
        Seed 0.
    """
    return RigConfig(name=name, description=description, seed=0, sample_rate_hz=sample_rate_hz, params=params,
                     limit_v=np.full(params.n_inputs, float(limit_v)), noise_rms_um=np.zeros(params.n_outputs),
                     quantum_um=0.0)


def builtin_rigs() -> list[str]:
    """Names of the rigs shipped with mbwpipe.

    Returns
    -------
    list of str
        File stems in ``mbwpipe/rigs/``, sorted.
    """
    folder = resources.files("mbwpipe") / "rigs"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def per_channel(value: Any, count: int, what: str) -> FloatArray:
    """One number per channel from one number or ``count`` numbers.

    Parameters
    ----------
    value : float or sequence of float
        One number (repeated) or ``count`` numbers.
    count : int
        Number of channels.
    what : str
        Names the setting in the error.

    Returns
    -------
    ndarray, shape (count,)

    Raises
    ------
    InputError
        Another number of values, or non-finite ones.
    """
    arr = np.array(value, dtype=np.float64).reshape(-1)
    if arr.size == 1:
        arr = np.full(count, float(arr[0]))
    if arr.shape != (count,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{what} must be one number or {count} numbers")
    return arr


TOP_KEYS = ("format", "version", "name", "description", "seed", "sample_rate_hz", "inputs", "outputs",
            "amplifier", "sensor", "model", "effects")
TABLE_KEYS = {"amplifier": ("limit_v",), "sensor": ("noise_rms_um", "quantum_um", "bandwidth_hz"),
              "model": ("D", "A", "B", "Gamma")}


def check_keys(table: Mapping[str, Any], known: Sequence[str], *, prefix: str = "") -> None:
    """A key the format does not know is an error naming it and the closest known key (a typo is not a default).

    Parameters
    ----------
    table : mapping
        The table read.
    known : sequence of str
        The keys it may have.
    prefix : str
        Put before the keys in the error (e.g. ``"sensor."``).

    Returns
    -------
    None

    Raises
    ------
    InputError
        An unknown key.
    """
    import difflib

    for key in table:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
            hint = f" (did you mean {prefix}{close[0]}?)" if close else f" (known: {', '.join(known)})"
            raise InputError(f"unknown key {prefix}{key}{hint}")


def parse_rig(text: str, *, origin: str = "<rig>") -> RigConfig:
    """Parse rig TOML text.

    Parameters
    ----------
    text : str
        The TOML text.
    origin : str
        Where it came from, named in the errors; its stem is the rig's name
        when the text has none.

    Returns
    -------
    RigConfig

    Raises
    ------
    FormatError
        Not TOML, another format, a newer version, missing or unknown keys,
        or invalid values.  The ``[[effects]]`` tables are only checked for
        a ``type`` here (the effects check the rest when the rig is built).
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FormatError(f"{origin}: not valid TOML ({exc})") from None
    if doc.get("format") != FORMAT_NAME:
        raise FormatError(f"{origin}: not an {FORMAT_NAME} file (needs format = \"{FORMAT_NAME}\")")
    check_version(origin, "rig", doc.get("version"), FORMAT_VERSION)
    try:
        check_keys(doc, TOP_KEYS)
        for table, keys in TABLE_KEYS.items():
            if table in doc:
                if not isinstance(doc[table], dict):
                    raise InputError(f"[{table}] must be a table")
                check_keys(doc[table], keys, prefix=f"{table}.")
        params = BoucWenParams.from_mapping(doc["model"], inputs=doc["inputs"], outputs=doc["outputs"])
        k, n = params.n_inputs, params.n_outputs
        amp = doc.get("amplifier", {})
        sensor = doc.get("sensor", {})
        limit = per_channel(amp.get("limit_v", DEFAULT_LIMIT_V), k, "amplifier.limit_v")
        if np.any(limit <= 0):
            raise InputError("amplifier.limit_v must be positive")
        noise = per_channel(sensor.get("noise_rms_um", 0.0), n, "sensor.noise_rms_um")
        if np.any(noise < 0):
            raise InputError("sensor.noise_rms_um must be >= 0")
        bandwidth = float(sensor.get("bandwidth_hz", 0.0))
        if not np.isfinite(bandwidth) or bandwidth < 0:
            raise InputError("sensor.bandwidth_hz must be >= 0")
        quantum = float(sensor.get("quantum_um", 0.0))
        if not np.isfinite(quantum) or quantum < 0:
            raise InputError("sensor.quantum_um must be >= 0")
        rate = float(doc.get("sample_rate_hz", DEFAULT_SAMPLE_RATE_HZ))
        if not np.isfinite(rate) or rate <= 0:
            raise InputError("sample_rate_hz must be positive")
        seed = int(doc.get("seed", 0))
        if seed < 0:
            raise InputError("seed must be >= 0")
        effects = doc.get("effects", [])
        if not isinstance(effects, list) or not all(isinstance(e, dict) and "type" in e for e in effects):
            raise InputError("[[effects]] tables each need a 'type'")
    except KeyError as exc:
        raise FormatError(f"{origin}: rig file lacks {exc}") from None
    except (InputError, TypeError, ValueError) as exc:
        raise FormatError(f"{origin}: {exc}") from None
    return RigConfig(
        name=str(doc.get("name", Path(origin).stem)),
        description=str(doc.get("description", "")),
        seed=seed,
        sample_rate_hz=rate,
        params=params,
        limit_v=limit,
        noise_rms_um=noise,
        quantum_um=quantum,
        effects=tuple(effects),
        sensor_bandwidth_hz=bandwidth,
        text=text,
    )


def load_rig(name_or_path: str | os.PathLike[str] | None = None) -> RigConfig:
    """Load a rig from a TOML path or a built-in name (default: the paper's PT230.94).

    Parameters
    ----------
    name_or_path : str or path-like, optional
        A ``.toml`` file, or the name of a built-in rig (``.`` and ``-`` read
        as ``_``); default :data:`DEFAULT_RIG`.

    Returns
    -------
    RigConfig

    Raises
    ------
    FormatError
        No such file or built-in rig, or a file :func:`parse_rig` refuses.
    """
    if name_or_path is None:
        name_or_path = DEFAULT_RIG
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise FormatError(f"{p}: no such rig file")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise FormatError(f"{p}: not a text (TOML) file") from None
        return parse_rig(text, origin=str(p))
    name = str(name_or_path).replace(".", "_").replace("-", "_")
    if name not in builtin_rigs():
        raise FormatError(f"no rig file or built-in rig {str(name_or_path)!r} (built-in: {', '.join(builtin_rigs())})")
    text = (resources.files("mbwpipe") / "rigs" / f"{name}.toml").read_text(encoding="utf-8")
    return parse_rig(text, origin=f"built-in rig {name}")
