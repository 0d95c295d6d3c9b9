"""Where the MJCF files live, from a source checkout, an editable install or a wheel.

The wheel carries ``models/`` inside the package as ``quadsim/models``; a source
checkout or an editable install keeps it at the repository root beside
``quadsim/``.  Both are looked up, package copy first.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["model_path", "MODELS_DIRS"]

_PKG = Path(__file__).resolve().parent
MODELS_DIRS = (_PKG / "models", _PKG.parent / "models")


def model_path(filename: str) -> Path:
    """Absolute path of ``models/<filename>``; raises FileNotFoundError naming where it looked."""
    for d in MODELS_DIRS:
        path = d / filename
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"model file {filename!r} not found in " + " or ".join(str(d) for d in MODELS_DIRS)
    )
