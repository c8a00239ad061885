"""mbwpipe: multivariable Bouc-Wen modelling and feedforward control of piezo actuators.

Python API (the command line is a thin layer over it)::

    from mbwpipe import load_params, simulate
    params = load_params("params.json")
    Y = simulate(params, U)          # U (N, k) in V  ->  Y (N, n) in µm
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ._version import __version__

# the public names, loaded on first use (PEP 562): `import mbwpipe` (and `mbwpipe --help`) does not load
# numpy or the kernel compiler until a name that needs them is read
_LAZY = {
    "BoucWenParams": "model", "simulate": "model", "simulate_state": "model",
    "load_params": "formats.params", "save_params": "formats.params",
    "Experiment": "formats.recording", "Recording": "formats.recording",
    "read_recording": "formats.recording", "write_recording": "formats.recording",
}

if TYPE_CHECKING:
    from .formats.params import load_params, save_params
    from .formats.recording import Experiment, Recording, read_recording, write_recording
    from .model import BoucWenParams, simulate, simulate_state


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'mbwpipe' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "BoucWenParams",
    "Experiment",
    "Recording",
    "__version__",
    "load_params",
    "read_recording",
    "save_params",
    "simulate",
    "simulate_state",
    "write_recording",
]
