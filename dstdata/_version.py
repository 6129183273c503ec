"""The package version, in a module of its own so that any module of dstdata can name it
without importing the package's public API (which imports the store)."""

__version__ = "0.1.0"
