"""The parameter file: an identified multivariable Bouc-Wen model as JSON.

Format ``mbwpipe.params``, version 1 (a static model) or 2 (with linear dynamics)::

    {
      "format": "mbwpipe.params", "version": 1, "mbwpipe_version": "0.1.0",
      "inputs": ["x", "y", "z"], "outputs": ["x", "y", "z"],
      "units": {"D": "µm/V", "A": "µm/V", "B": "1/V", "Gamma": "1/V"},
      "D": [[...]], "A": [[...]], "B": [[...]], "Gamma": [[...]],   # n x k
      "fit": {...},              # quality per transfer and experiment
      "identifiability": {...},  # what the data determined, conventions used
      "provenance": {...},       # input hash, experiments used, options
      "effects": [...],          # optional (augmented models from diagnose):
                                 # [[effects]] tables of mbwpipe.effects
      "dynamics": {...}          # version 2 only: the linear dynamics joined to
    }                            # the hysteresis (mbwpipe.dynamics)

A file with ``dynamics`` is version 2: ``inputs`` and ``outputs`` name the
device's k inputs and n outputs, ``D, A, B, Gamma`` are the hysteresis
(n_w x n_z, named by ``dynamics.hysteresis_outputs`` and
``dynamics.hysteresis_inputs``) and ``dynamics`` holds ``structure``
(``cascade`` or ``feedback``), ``order``, ``sample_time_s`` and the matrices
``A, B_u, B_w, C, D_u, D_w, C_z, D_zu`` of :class:`mbwpipe.dynamics.DynamicModel`.
A static model is written as version 1, as it always was; version 1 files
read as static models (order 0).

Readers accept versions up to ``FORMAT_VERSION`` and refuse a top-level key
not in :data:`KEYS`, naming the closest known key.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._version import __version__
from .._io import check_keys, read_json_document, to_json, write_bytes_atomic
from ..errors import FormatError, InputError
from ..dynamics import LINEAR_FIELDS, DynamicModel
from ..model import BoucWenParams

FORMAT_NAME = "mbwpipe.params"
FORMAT_VERSION = 2
#: The version of a file without dynamics (a static model), as such files have always been written.
STATIC_VERSION = 1
UNITS = {"D": "µm/V", "A": "µm/V", "B": "1/V", "Gamma": "1/V"}
#: Units of the hysteresis and of the linear part of a dynamic model: u in V, y in µm; z, w and the states x in
#: the units the model gives them (identify's: z in V for a cascade, in µm for feedback, w in V in both).
DYNAMIC_UNITS = {"D": "w per z", "A": "w per z", "B": "1 per z", "Gamma": "1 per z", "sample_time_s": "s",
                 "B_u": "x per V", "B_w": "x per w", "C": "µm per x", "D_u": "µm/V", "D_w": "µm per w",
                 "C_z": "z per x", "D_zu": "z per V"}
#: The top-level keys a parameter file may have (every version).
KEYS = ("format", "version", "mbwpipe_version", "inputs", "outputs", "units", "D", "A", "B", "Gamma", "fit",
        "identifiability", "provenance", "effects", "dynamics")
#: The keys of the ``dynamics`` table.
DYNAMICS_KEYS = ("structure", "order", "sample_time_s", "hysteresis_inputs", "hysteresis_outputs") + LINEAR_FIELDS


@dataclass(frozen=True, eq=False)
class ParamsFile:
    """Contents of a parameter file: the model and what was said about it.

    Parameters
    ----------
    params : BoucWenParams
        The model.
    fit : dict
        Fit quality per transfer and experiment (JSON-serialisable).
    identifiability : dict
        What the data determined and the conventions used.
    provenance : dict
        Input hash, experiments used, options.
    effects : tuple of dict
        ``[[effects]]`` tables of an augmented model (from diagnose); empty
        for a plain model.
    dynamics : DynamicModel, optional
        The whole model when it has linear dynamics (order >= 1); its
        ``hysteresis`` is then ``params``.  None for a static model.
    """

    params: BoucWenParams
    fit: dict[str, Any] = field(default_factory=dict)
    identifiability: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    effects: tuple[dict[str, Any], ...] = ()  # augmented model: mbwpipe.effects tables (diagnose)
    dynamics: DynamicModel | None = None

    def __post_init__(self) -> None:
        if self.dynamics is not None:
            if self.dynamics.order == 0:
                raise InputError("a model of order 0 is static: give its hysteresis as params, dynamics None")
            if self.dynamics.hysteresis != self.params:
                raise InputError("params must be the dynamic model's hysteresis")
            if self.effects:
                raise InputError("effects tables belong to static (augmented) models, not to dynamic ones")

    @property
    def model(self) -> DynamicModel:
        """The model as a :class:`~mbwpipe.dynamics.DynamicModel` (order 0 for a static one)."""
        return self.dynamics if self.dynamics is not None else DynamicModel.static(self.params)

    @property
    def structure(self) -> str:
        """``static``, ``cascade`` or ``feedback``."""
        return self.model.structure

    def static_params(self, path: str | os.PathLike[str], what: str) -> BoucWenParams:
        """The static model, or a one-line refusal for a dynamic one (a stage that cannot use dynamics).

        Parameters
        ----------
        path : path-like
            The file, for the message.
        what : str
            What needs a static model (e.g. ``"evaluate"``), for the message.

        Returns
        -------
        BoucWenParams

        Raises
        ------
        InputError
            The file holds a model with dynamics.
        """
        if self.dynamics is not None:
            raise InputError(f"{path}: a {self.dynamics.structure} model of order {self.dynamics.order}; "
                             f"{what} takes a static model (order 0) and does not simplify one silently")
        return self.params


def params_to_json(doc: ParamsFile) -> str:
    """The text of a parameter file (format ``mbwpipe.params``, version ``FORMAT_VERSION``).

    Parameters
    ----------
    doc : ParamsFile
        The contents.

    Returns
    -------
    str
        Deterministic JSON text, ending with a newline.

    Raises
    ------
    InputError
        Non-finite numbers anywhere in it.
    """
    p = doc.params
    dyn = doc.dynamics
    body: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": STATIC_VERSION if dyn is None else FORMAT_VERSION,
        "mbwpipe_version": __version__,
        "inputs": list(p.inputs if dyn is None else dyn.inputs),
        "outputs": list(p.outputs if dyn is None else dyn.outputs),
        "units": UNITS if dyn is None else DYNAMIC_UNITS,
        "D": p.D.tolist(),
        "A": p.A.tolist(),
        "B": p.B.tolist(),
        "Gamma": p.Gamma.tolist(),
        "fit": doc.fit,
        "identifiability": doc.identifiability,
        "provenance": doc.provenance,
    }
    if doc.effects:
        body["effects"] = list(doc.effects)
    if dyn is not None:
        body["dynamics"] = dyn.linear_dict()
    try:
        return to_json(body)
    except ValueError as exc:
        raise InputError(f"parameter file would contain non-finite numbers: {exc}") from None


def save_params(path: str | os.PathLike[str], doc: ParamsFile | BoucWenParams | DynamicModel) -> None:
    """Write a parameter file atomically.

    Parameters
    ----------
    path : path-like
        The file to write (replaced if it exists).
    doc : ParamsFile, BoucWenParams or DynamicModel
        The contents, or a model alone.

    Returns
    -------
    None

    Raises
    ------
    InputError
        Non-finite numbers in the contents.
    """
    if isinstance(doc, BoucWenParams):
        doc = ParamsFile(params=doc)
    elif isinstance(doc, DynamicModel):
        doc = ParamsFile(params=doc.hysteresis, dynamics=doc if doc.order else None)
    write_bytes_atomic(path, params_to_json(doc).encode())


def read_params_file(path: str | os.PathLike[str]) -> ParamsFile:
    """Read and validate a parameter file (format name, version, shapes).

    Parameters
    ----------
    path : path-like
        The file.

    Returns
    -------
    ParamsFile

    Raises
    ------
    FormatError
        A missing file, not JSON, another format, a newer version, a
        top-level key not in :data:`KEYS` (named with the closest known
        key), or missing or invalid parameters.
    """
    p = Path(path)
    body = read_json_document(p, FORMAT_NAME, FORMAT_VERSION, "parameter")
    try:
        check_keys(body, KEYS)
    except InputError as exc:
        raise FormatError(f"{p}: parameter file has an {exc}") from None
    dynamics = None
    try:
        table = body.get("dynamics")
        if table is None:
            params = BoucWenParams.from_mapping(body, inputs=body["inputs"], outputs=body["outputs"])
        else:
            if body["version"] < FORMAT_VERSION or not isinstance(table, dict):
                raise InputError("a dynamics table needs version 2 and must be a table")
            try:
                check_keys(table, DYNAMICS_KEYS, prefix="dynamics.")
            except InputError as exc:
                raise FormatError(f"{p}: parameter file has an {exc}") from None
            params = BoucWenParams.from_mapping(body, inputs=table["hysteresis_inputs"],
                                                outputs=table["hysteresis_outputs"])
            dynamics = DynamicModel.from_linear_dict(params, table, inputs=body["inputs"], outputs=body["outputs"])
    except KeyError as exc:
        raise FormatError(f"{p}: parameter file lacks {exc}") from None
    except (InputError, TypeError, ValueError) as exc:
        raise FormatError(f"{p}: invalid parameters ({exc})") from None
    return ParamsFile(
        params=params,
        fit=body.get("fit", {}),
        identifiability=body.get("identifiability", {}),
        provenance=body.get("provenance", {}),
        effects=tuple(body.get("effects", ())),
        dynamics=dynamics,
    )


def load_params(path: str | os.PathLike[str]) -> BoucWenParams:
    """The static model of a parameter file, as a validated immutable :class:`BoucWenParams`.

    A file with dynamics is refused (:func:`read_params_file` and :attr:`ParamsFile.model` read it).

    Parameters
    ----------
    path : path-like
        The file.

    Returns
    -------
    BoucWenParams

    Raises
    ------
    FormatError
        As for :func:`read_params_file`.
    InputError
        The file holds a model with dynamics.
    """
    return read_params_file(path).static_params(path, "load_params")
