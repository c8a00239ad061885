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

    [dynamics]                  # optional linear dynamics joined to the [model]
    A = [[...]]                 # m x m, discrete time at 1/sample_rate_hz (see below)
    B_w = [[...]]               # m x n_w
    C = [[...]]                 # n x m, µm per state

    [[effects]]                 # optional unmodelled effects, applied in order
    type = "..."                # see mbwpipe.effects.EFFECTS

A rig with a ``[dynamics]`` table has a :class:`mbwpipe.dynamics.DynamicModel`
as its core: ``[model]`` holds its hysteresis (n_w x n_z) and ``[dynamics]``
the linear part (``A, B_u, B_w, C, D_u, D_w, C_z, D_zu``; defaults in
:data:`DYNAMICS_DEFAULTS`) and optionally ``sample_time_s`` (s, default
``1 / sample_rate_hz``), ``hysteresis_inputs`` and ``hysteresis_outputs``.
Instead of matrices, ``[model] params = "file.json"`` takes the whole model
from a parameter file (format 1 or 2, a path relative to the rig file).
A dynamic model's sample time must be ``1 / sample_rate_hz``.

Built-in rigs live in ``mbwpipe/rigs/`` and are named by their file stem.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._io import check_keys, check_version
from ..dynamics import LINEAR_FIELDS, DynamicModel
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
        The Bouc-Wen core (names of the inputs and outputs); with ``model``, the model's hysteresis (n_w x n_z).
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
    model : DynamicModel, optional
        The core when it has linear dynamics (order >= 1, sample time ``1 / sample_rate_hz``); None: the static
        core ``params``.
    model_source : dict
        Where a model given by ``[model] params`` came from: ``params`` (the path as written) and ``sha256``
        (of the file's bytes); empty when the rig file holds its model.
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
    model: DynamicModel | None = None
    model_source: dict[str, str] = field(default_factory=dict)

    @property
    def inputs(self) -> tuple[str, ...]:
        """Names of the k inputs."""
        return self.params.inputs if self.model is None else self.model.inputs

    @property
    def outputs(self) -> tuple[str, ...]:
        """Names of the n outputs."""
        return self.params.outputs if self.model is None else self.model.outputs

    @property
    def gain_um_per_v(self) -> FloatArray:
        """The rig's linear gain (n, k), µm/V: the core's D, or a dynamic model's DC gain at h = 0.

        The effects that scale with the core's gain (creep, asymmetry, sensor) read it.

        Raises
        ------
        InputError
            A dynamic model without a DC gain (its small-signal loop has a pole at 1).
        """
        if self.model is None:
            return self.params.D
        try:
            return self.model.dc_gain()
        except InputError as exc:
            raise InputError(f"rig {self.name}: {exc}") from None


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
            "amplifier", "sensor", "model", "dynamics", "effects")
TABLE_KEYS = {"amplifier": ("limit_v",), "sensor": ("noise_rms_um", "quantum_um", "bandwidth_hz"),
              "model": ("D", "A", "B", "Gamma", "params"),
              "dynamics": ("sample_time_s", "hysteresis_inputs", "hysteresis_outputs") + LINEAR_FIELDS}
#: What a ``[dynamics]`` table's optional matrices are when it leaves them out: no voltage path to the states
#: (``B_u``) or to the outputs (``D_u``), no direct hysteresis path to the outputs (``D_w``), the hysteresis driven
#: by the voltages alone (``C_z = 0``, ``D_zu = I``, when the hysteresis has k inputs): a cascade.
DYNAMICS_DEFAULTS = ("B_u", "D_u", "D_w", "C_z", "D_zu")
#: Largest relative difference between ``sample_rate_hz * sample_time_s`` and 1 taken as agreement.
RATE_TOLERANCE = 1e-9


def _names(doc: dict[str, Any], key: str, given: tuple[str, ...]) -> tuple[str, ...]:
    """The rig's ``inputs`` or ``outputs``: as the model names them, or as the file does when they agree."""
    if key not in doc:
        return given
    names = tuple(str(x) for x in doc[key])
    if names != given:
        raise InputError(f"{key} {list(names)} are not the model's {list(given)}")
    return names


def _dynamics(doc: dict[str, Any], table: dict[str, Any]) -> DynamicModel:
    """The model of an inline ``[dynamics]`` table joined to the ``[model]`` hysteresis."""
    inputs, outputs = tuple(doc["inputs"]), tuple(doc["outputs"])
    k, n = len(inputs), len(outputs)
    nw, nz = np.shape(np.array(doc["model"]["D"], dtype=np.float64))
    h_in = tuple(table.get("hysteresis_inputs", inputs if nz == k else [f"z{j + 1}" for j in range(nz)]))
    h_out = tuple(table.get("hysteresis_outputs", outputs if nw == n else [f"w{i + 1}" for i in range(nw)]))
    hysteresis = BoucWenParams.from_mapping(doc["model"], inputs=h_in, outputs=h_out)
    A = np.array(table["A"], dtype=np.float64)
    if A.ndim != 2 or A.size == 0:
        raise InputError("dynamics.A must be a square matrix of at least one state (a static rig has no [dynamics])")
    m = A.shape[0]
    if "D_zu" not in table and nz != k:
        raise InputError(f"dynamics.D_zu is needed: the hysteresis has {nz} inputs, the rig {k}")
    shapes = {"B_u": (m, k), "D_u": (n, k), "D_w": (n, nw), "C_z": (nz, m)}
    defaults = {name: np.eye(k) if name == "D_zu" else np.zeros(shapes[name]) for name in DYNAMICS_DEFAULTS}
    body = {name: table.get(name, defaults.get(name)) for name in LINEAR_FIELDS}
    missing = [name for name, value in body.items() if value is None]
    if missing:
        raise InputError(f"[dynamics] lacks {', '.join(missing)}")
    try:
        return DynamicModel.from_linear_dict(hysteresis, dict(body, sample_time_s=table["sample_time_s"]),
                                             inputs=inputs, outputs=outputs)
    except InputError as exc:
        raise InputError(f"[dynamics]: {exc}") from None


def _core(doc: dict[str, Any], base: Path) -> tuple[BoucWenParams, DynamicModel | None, dict[str, str]]:
    """The rig's core: the static ``[model]``, ``[model]`` with ``[dynamics]``, or a ``[model] params`` file."""
    from .._io import sha256_file
    from .params import read_params_file

    table = doc["model"]
    if "params" not in table:
        if "dynamics" not in doc:
            return BoucWenParams.from_mapping(table, inputs=doc["inputs"], outputs=doc["outputs"]), None, {}
        return (model := _dynamics(doc, doc["dynamics"])).hysteresis, model, {}
    if len(table) > 1 or "dynamics" in doc:
        raise InputError("[model] params takes the whole model from its file: no D, A, B, Gamma or [dynamics] beside it")
    path = base / str(table["params"])
    pf = read_params_file(path)
    if pf.effects:
        raise InputError(f"model.params: {path} is an augmented model; give its effects as [[effects]] tables")
    model = pf.model
    _names(doc, "inputs", model.inputs)
    _names(doc, "outputs", model.outputs)
    source = {"params": str(table["params"]), "sha256": sha256_file(path)}
    return pf.params, (model if model.order else None), source


def parse_rig(text: str, *, origin: str = "<rig>", base: str | os.PathLike[str] | None = None) -> RigConfig:
    """Parse rig TOML text.

    Parameters
    ----------
    text : str
        The TOML text.
    origin : str
        Where it came from, named in the errors; its stem is the rig's name
        when the text has none.
    base : path-like, optional
        The folder a relative ``[model] params`` path is taken from (default:
        the current directory; :func:`load_rig` gives the rig file's folder).

    Returns
    -------
    RigConfig

    Raises
    ------
    FormatError
        Not TOML, another format, a newer version, missing or unknown keys,
        or invalid values.  The ``[[effects]]`` tables are only checked for
        a ``type`` here (the effects check the rest when the rig is built);
        a dynamic model whose sample time is not ``1 / sample_rate_hz``; a
        ``[model] params`` file :func:`mbwpipe.formats.params.read_params_file`
        refuses.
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
        given_rate = float(doc.get("sample_rate_hz", DEFAULT_SAMPLE_RATE_HZ))
        if not np.isfinite(given_rate) or given_rate <= 0:
            raise InputError("sample_rate_hz must be positive")
        if "dynamics" in doc:
            doc["dynamics"].setdefault("sample_time_s", 1.0 / given_rate)
        params, model, model_source = _core(doc, Path.cwd() if base is None else Path(base))
        k, n = (params.n_inputs, params.n_outputs) if model is None else (model.n_inputs, model.n_outputs)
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
        default_rate = DEFAULT_SAMPLE_RATE_HZ if model is None else 1.0 / model.sample_time_s
        rate = float(doc.get("sample_rate_hz", default_rate))
        if model is not None and not abs(rate * model.sample_time_s - 1.0) <= RATE_TOLERANCE:
            raise InputError(f"sample_rate_hz = {rate:g} Hz, but the dynamic model's sample time is "
                             f"{model.sample_time_s:g} s ({1.0 / model.sample_time_s:g} Hz): they must agree")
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
        model=model,
        model_source=model_source,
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
        return parse_rig(text, origin=str(p), base=p.parent)
    name = str(name_or_path).replace(".", "_").replace("-", "_")
    if name not in builtin_rigs():
        raise FormatError(f"no rig file or built-in rig {str(name_or_path)!r} (built-in: {', '.join(builtin_rigs())})")
    text = (resources.files("mbwpipe") / "rigs" / f"{name}.toml").read_text(encoding="utf-8")
    return parse_rig(text, origin=f"built-in rig {name}")
