"""The names the command line offers for its choices, without the modules that implement them.

``mbwpipe --help`` reads these; importing them must not load numpy or the kernel compiler.  Each is
re-exported by the module that gives it meaning (``mbwpipe.compensate.CompensatorName``, ...).
"""

from __future__ import annotations

from typing import Literal

SolverName = Literal["lm", "trf"]  # mbwpipe._lsq: own Levenberg-Marquardt, or scipy's trf
CompensatorName = Literal["bouc-wen", "augmented", "linear", "inverse-d"]  # mbwpipe.compensate
LoopName = Literal["exact", "previous"]  # mbwpipe.compensate: how the loop U -> H(U) -> U is closed
BaselineName = Literal["linear", "inverse-d", "none"]  # compensators that need no hysteresis model, or none
OnSaturation = Literal["warn", "stop"]  # mbwpipe.compensate: a command beyond the amplifier limit
Method = Literal["auto", "staged", "joint"]  # mbwpipe.identify
Structure = Literal["auto", "static", "cascade", "feedback"]  # mbwpipe.identify: hysteresis with or without dynamics
DiagnoseStructure = Literal["cascade", "feedback", "both"]  # mbwpipe.diagnose.periodic: the dynamic candidate
InitialState = Literal["auto", "zero", "rest", "fit"]  # mbwpipe.identify: the hysteresis state at a record's start
ArraySplit = Literal["realisation", "period"]  # mbwpipe.ingest: one experiment per realisation, or per period
Campaign = Literal["single", "compound"]  # mbwpipe.scenario: blind campaigns
