"""The single source of flinn's version (read by the package, the build and the CLI)."""

__version__ = "0.1.0"
