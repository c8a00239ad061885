"""File formats: one module per format, each owning its name, version, writer and reader."""
