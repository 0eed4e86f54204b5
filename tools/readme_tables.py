"""The README's result tables, rendered from results/<name>/tables.json.

    python tools/readme_tables.py --check     # exit 1 with a diff when README.md differs
    python tools/readme_tables.py --write     # rewrite the marked blocks of README.md

A block in README.md names a results folder and, optionally, some of its worlds (default:
every world of its tables.json); everything between the two markers is generated:

    <!-- tables: results/paper desert -->
    | algorithm | seeds | energy [u] | ...
    <!-- /tables -->

Each world's table is the one ``econav experiments`` writes to that folder's tables.md
(:func:`econav.training.experiments.report`), rebuilt from tables.json with the same cell
formatting (:func:`~econav.training.experiments.md_row`, :func:`~econav.training.experiments.algo_row`),
so the README, tables.md and tables.json give the same numbers. A block with several worlds
puts each world's name in bold above its table.
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import sys
from pathlib import Path
from typing import Any

from econav.training.experiments import algo_row, md_row

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
HEADER: tuple[str, ...] = ("algorithm", "seeds", "energy [u]", "path [m]", "success", "collisions")
HEADER += ("AD-Dueling improvement", "train [min]")
"""The columns of report()'s tables."""
BLOCK = re.compile(r"(<!-- tables: (?P<spec>[^>]*?) -->\n)(?P<body>.*?)(<!-- /tables -->)", re.DOTALL)
"""A generated block: its opening marker, the generated lines, its closing marker."""
FIX = "python tools/readme_tables.py --write"


class TablesError(ValueError):
    """A marker names a folder without tables.json or a world it does not have."""


def world_table(world: str, t: dict[str, Any]) -> list[str]:
    """One world's table of tables.json, as its tables.md section holds it (below the heading)."""
    lines = [md_row(HEADER), md_row(["---"] * len(HEADER))]
    lines += [algo_row(a, r) for a, r in t["rows"].items()]
    oracle = [
        ("oracle min-energy", t["oracle_min_energy"], t["oracle_min_energy_length"]),
        ("oracle shortest", t["oracle_shortest_energy"], t["oracle_shortest_length"]),
    ]
    if t.get("oracle_min_energy_driven") is not None:  # absent: not driven; null: no drive arrived
        driven = (
            "oracle min-energy, driven",
            t["oracle_min_energy_driven"],
            t["oracle_min_energy_driven_length"],
        )
        oracle.append(driven)
    for label, e, length in oracle:
        lines.append(md_row([label, "-", f"{e:.2f}", f"{length:.2f}", "-", "-", "-", "-"]))
    if not t["rows"]:
        lines += ["", f"No cells of the {world} world have run yet."]
    return lines


def load_tables(folder: str, root: Path = ROOT) -> dict[str, Any]:
    """The tables.json of a results folder (a path relative to ``root``)."""
    path = root / folder / "tables.json"
    if not path.is_file():
        raise TablesError(f"{folder}: no tables.json there")
    tables: dict[str, Any] = json.loads(path.read_text())
    return tables


def render_block(spec: str, root: Path = ROOT) -> list[str]:
    """The generated lines of a block whose marker reads ``<!-- tables: SPEC -->``."""
    folder, *worlds = spec.split()
    tables = load_tables(folder, root)
    for w in worlds:
        if w not in tables:
            raise TablesError(f"{folder}: no world {w!r} in tables.json (it has {', '.join(tables)})")
    chosen = worlds or list(tables)
    if len(chosen) == 1:
        return world_table(chosen[0], tables[chosen[0]])
    lines: list[str] = []
    for w in chosen:
        lines += [*([""] if lines else []), f"**{w}**", "", *world_table(w, tables[w])]
    return lines


def render(text: str, root: Path = ROOT) -> str:
    """``text`` with every marked block regenerated from its tables.json."""
    if text.count("<!-- tables:") != len(BLOCK.findall(text)):
        raise TablesError("a '<!-- tables: ... -->' marker has no '<!-- /tables -->' after it")

    def block(m: re.Match[str]) -> str:
        return m.group(1) + "\n".join(render_block(m.group("spec"), root)) + "\n" + m.group(4)

    return BLOCK.sub(block, text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="exit 1 with a diff when the README differs")
    mode.add_argument("--write", action="store_true", help="rewrite the README's marked blocks")
    p.add_argument(
        "--readme", type=Path, default=README, help="the file with the markers (default: README.md)"
    )
    args = p.parse_args(argv)
    text = args.readme.read_text()
    try:
        new = render(text, args.readme.resolve().parent)
    except TablesError as e:
        print(f"{args.readme}: {e}", file=sys.stderr)
        return 2
    if args.write:
        if new != text:
            args.readme.write_text(new)
        state = "rewritten" if new != text else "unchanged"
        print(f"{args.readme}: {len(BLOCK.findall(new))} tables blocks, {state}")
        return 0
    if new == text:
        return 0
    name = str(args.readme)
    sys.stdout.writelines(
        difflib.unified_diff(text.splitlines(True), new.splitlines(True), name, f"{name} (tables.json)")
    )
    print(f"{args.readme}: its result tables differ from their tables.json; run {FIX}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
