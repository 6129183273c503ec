"""Where the JSON schema files are: the frames table and manifest of a store, the folder
source's intrinsics file, the segmenter model card (``*-v<N>.json``).

Their home is the top-level ``schemas/`` folder of the source tree, which an editable install
(``pip install -e .``) reads in place; a wheel (``pip install .``) carries them as
``dstdata/schemas/`` (``pyproject.toml`` maps the folder in as package data).
``$DST_SCHEMAS_DIR`` overrides both.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["schemas_dir"]

_PACKAGE = Path(__file__).resolve().parent


def schemas_dir() -> Path:
    """The folder holding the schema files: ``$DST_SCHEMAS_DIR`` if set, else the copy
    installed with the package, else the source tree's ``schemas/`` (the path named in the
    error when a file is missing from all of them)."""
    env = os.environ.get("DST_SCHEMAS_DIR")
    if env:
        return Path(env)
    installed = _PACKAGE / "schemas"
    if installed.is_dir():
        return installed
    return _PACKAGE.parent / "schemas"
