"""The package version (dstdata and dsttrain ship together as the ``dst`` distribution)."""

__version__ = "0.1.0"
