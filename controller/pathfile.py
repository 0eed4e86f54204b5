"""Reading a path from CSV: columns x, y, z in metres, a header row, one point per row."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from econav.errors import PathFileError

COLUMNS = ("x", "y", "z")


def read_path_csv(path: str | Path) -> NDArray[np.float64]:
    """Read an (N, 3) path of x, y, z [m] from a CSV file with a header row.

    Extra columns are ignored; column names are matched case-insensitively; every row has as
    many fields as the header.

    Raises:
        PathFileError: the file cannot be read, a column is missing, a value is not a finite
            number, a row has more or fewer fields than the header, or there are fewer than two
            points.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")  # tolerate the byte-order mark spreadsheets write
    except (OSError, UnicodeDecodeError) as e:
        raise PathFileError(f"{p}: cannot read: {e}") from e
    reader = csv.reader(text.splitlines())
    try:
        header = next(reader)
    except StopIteration:
        raise PathFileError(f"{p}: empty file: expected a header row with columns x, y, z") from None
    names = [h.strip().lower() for h in header]
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise PathFileError(f"{p}: line 1: header lacks column(s) {', '.join(missing)} (found: {header})")
    repeated = [c for c in COLUMNS if names.count(c) > 1]
    if repeated:
        raise PathFileError(f"{p}: line 1: column(s) {', '.join(repeated)} appear more than once")
    idx = [names.index(c) for c in COLUMNS]
    points: list[tuple[float, float, float]] = []
    for row in reader:
        line = reader.line_num
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != len(names):
            raise PathFileError(f"{p}: line {line}: expected {len(names)} columns, found {len(row)}")
        values = []
        for c, i in zip(COLUMNS, idx, strict=True):
            cell = row[i].strip()
            try:
                v = float(cell)
            except ValueError:
                raise PathFileError(f"{p}: line {line}: column {c} is not a number: {cell!r}") from None
            if not math.isfinite(v):
                raise PathFileError(f"{p}: line {line}: column {c} is not finite: {cell!r}")
            values.append(v)
        points.append((values[0], values[1], values[2]))
    if len(points) < 2:
        raise PathFileError(f"{p}: a path needs at least 2 points, found {len(points)}")
    return np.array(points, dtype=np.float64)
