"""The README's result tables are those of results/*/tables.json (tools/readme_tables.py)."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "readme_tables.py"
RESULTS = sorted(p.parent for p in ROOT.glob("results/*/tables.json"))


def _tool():
    spec = importlib.util.spec_from_file_location("readme_tables", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


rt = _tool()


def test_the_readmes_tables_are_those_of_tables_json():
    text = (ROOT / "README.md").read_text()
    assert rt.render(text) == text, "README.md's result tables differ: python tools/readme_tables.py --write"


def test_every_results_folder_has_a_table_in_the_readme():
    specs = [m.group("spec").split()[0] for m in rt.BLOCK.finditer((ROOT / "README.md").read_text())]
    assert sorted(set(specs)) == [str(p.relative_to(ROOT)) for p in RESULTS]


@pytest.mark.parametrize("folder", RESULTS, ids=lambda p: p.name)
def test_a_world_table_is_its_tables_md_section(folder):
    # the generator and experiments.report() format a world's table the same way
    md = (folder / "tables.md").read_text()
    for world, t in json.loads((folder / "tables.json").read_text()).items():
        section = f"## {world}\n\n" + "\n".join(rt.world_table(world, t)) + "\n"
        assert section in md, f"{folder.name}/{world}"


def _readme(tmp_path, body):
    (tmp_path / "results" / "x").mkdir(parents=True)
    t = json.loads((ROOT / "results" / "forest" / "tables.json").read_text())
    (tmp_path / "results" / "x" / "tables.json").write_text(json.dumps(t))
    readme = tmp_path / "README.md"
    readme.write_text(f"text\n<!-- tables: results/x -->\n{body}<!-- /tables -->\nmore text\n")
    return readme


def test_check_fails_with_a_diff_and_write_repairs(tmp_path):
    readme = _readme(tmp_path, "| a hand-copied table |\n")
    check = [sys.executable, str(TOOL), "--readme", str(readme), "--check"]
    out = subprocess.run(check, capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 1
    assert "-| a hand-copied table |" in out.stdout and "+| dueling | 3 | 11.15 |" in out.stdout
    write = subprocess.run([*check[:-1], "--write"], capture_output=True, text=True, cwd=tmp_path)
    assert write.returncode == 0, write.stderr
    assert subprocess.run(check, capture_output=True, cwd=tmp_path).returncode == 0
    text = readme.read_text()
    assert text.startswith("text\n<!-- tables: results/x -->\n| algorithm |") and text.endswith("more text\n")


def test_a_number_changed_in_the_json_shows_in_the_readme(tmp_path):
    readme = _readme(tmp_path, "")
    text = rt.render(readme.read_text(), tmp_path)
    t = json.loads((tmp_path / "results" / "x" / "tables.json").read_text())
    t["forest"]["rows"]["dueling"]["energy"] = 10.0
    (tmp_path / "results" / "x" / "tables.json").write_text(json.dumps(t))
    again = rt.render(text, tmp_path)
    assert "| dueling | 3 | 10.00 |" in again and "| dueling | 3 | 11.15 |" not in again


def test_a_bad_marker_is_named(tmp_path):
    _readme(tmp_path, "")
    with pytest.raises(rt.TablesError, match="no world 'desert'"):
        rt.render("<!-- tables: results/x desert -->\n<!-- /tables -->\n", tmp_path)
    with pytest.raises(rt.TablesError, match=r"no tables\.json"):
        rt.render("<!-- tables: results/y -->\n<!-- /tables -->\n", tmp_path)
    with pytest.raises(rt.TablesError, match="no '<!-- /tables -->'"):
        rt.render("<!-- tables: results/x -->\n", tmp_path)
