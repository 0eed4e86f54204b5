"""Strict JSON output: every file and every ``--json`` that econav writes is RFC 8259 JSON.

A figure nothing measured (a mean over no successful episode, a NaN or an infinity) is written
as ``null``; ``allow_nan=False`` then guarantees no ``NaN`` or ``Infinity`` token escapes. This
module imports only the standard library: the onboard controller uses it too.
"""

from __future__ import annotations

import json
import math
from typing import Any


def finite(x: Any) -> Any:
    """``x`` (dicts, lists, tuples, numbers) with every non-finite float as None."""
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def dumps(x: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`finite` ``(x)``, strict (``allow_nan=False``)."""
    return json.dumps(finite(x), allow_nan=False, **kwargs)
