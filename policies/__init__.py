"""The shipped policies, one ONNX file and one model card per world, read as package data."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def policy_path(world: str) -> Path:
    """The shipped ONNX policy of ``world`` ("desert", "forest", "rocky") as a file path.

    Raises FileNotFoundError naming the world when none is shipped for it.
    """
    path = Path(str(resources.files(__name__) / f"{world}.onnx"))
    if not path.is_file():
        raise FileNotFoundError(f"no shipped policy for world {world!r} ({path})")
    return path
