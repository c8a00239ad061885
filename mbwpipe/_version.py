"""The package's version, in a module of its own: every module imports it from here, not from the package
(whose ``__init__`` imports the formats: importing it back from them would close an import circle)."""

__version__ = "0.1.0"
