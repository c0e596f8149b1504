"""The package version (the expert cache's key reads it)."""

__version__ = "0.2.0"
