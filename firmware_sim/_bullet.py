"""PyBullet, imported so that its C-level chatter cannot corrupt a command's output.

PyBullet prints its build time on import and "argv[0]=" on connecting, from C, on file
descriptor 1: ``econav evaluate --json`` would not print valid JSON. Both go to stderr.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Point file descriptor 1 at stderr for the block."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


with stdout_to_stderr():
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

__all__ = ["BulletClient", "pybullet", "stdout_to_stderr"]
