"""The package's version, kept here and nowhere else.

``pyproject.toml`` reads it (``[tool.setuptools.dynamic]``), so that the installed distribution, ``mbwpipe
--version``, the provenance every output records and the documentation all give the same number; CHANGELOG.md's
newest release heading names it too (``tests/test_changelog.py``).  Every module imports it from here, not from the
package, whose ``__init__`` imports the formats: importing it back from them would close an import circle.
"""

__version__ = "0.11.0"
