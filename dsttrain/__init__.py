"""dsttrain: the thin trainer — streaming, training, scale fitting and evaluation."""

from __future__ import annotations

from dsttrain._version import __version__

__all__ = ["__version__"]
