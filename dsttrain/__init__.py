"""dsttrain: the thin trainer — streaming, training, scale fitting and evaluation."""

from __future__ import annotations

__version__ = "0.1.0"
