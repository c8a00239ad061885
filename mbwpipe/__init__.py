"""mbwpipe: multivariable Bouc-Wen modelling and feedforward control of piezo actuators.

Python API (the command line is a thin layer over it)::

    from mbwpipe import load_params, simulate
    params = load_params("params.json")
    Y = simulate(params, U)          # U (N, k) in V  ->  Y (N, n) in µm
"""

from ._version import __version__

from .formats.params import load_params, save_params
from .formats.recording import Experiment, Recording, read_recording, write_recording
from .model import BoucWenParams, simulate, simulate_state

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
