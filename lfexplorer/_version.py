"""The package version (one place: the package, the cache keys and the certificates read it)."""

__version__ = "0.1.0"
