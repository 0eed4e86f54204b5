import ast
import importlib
import os
import pkgutil
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("protocol", "controller", "firmware_sim", "training", "export", "policies")
"""The folders that install beneath ``econav`` (pyproject.toml's package-dir)."""


def test_onboard_packages_import_no_training_dependencies():
    code = """
import importlib, pkgutil, sys
import econav.controller as controller, econav.protocol as protocol
for pkg in (controller, protocol):
    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
        importlib.import_module(m.name)
# scipy is allowed: the planner, the map and route filters and the EKF use it
bad = sorted(m for m in ("torch", "pybullet", "gymnasium", "onnx", "matplotlib") if m in sys.modules)
print(",".join(bad))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""


def test_every_module_imports():
    for pkg_name in ("econav", *(f"econav.{n}" for n in SUBPACKAGES)):
        pkg = importlib.import_module(pkg_name)
        for m in pkgutil.walk_packages(pkg.__path__, pkg_name + "."):
            if not m.name.endswith("__main__"):
                importlib.import_module(m.name)


def test_every_folder_installs_beneath_econav():
    for name in SUBPACKAGES:
        pkg = importlib.import_module(f"econav.{name}")
        assert Path(pkg.__file__).parent == ROOT / name, name
        assert Path(pkg.__file__).name == "__init__.py", f"econav.{name} is a namespace package"


def test_no_module_imports_a_folder_by_its_bare_name():
    bare = set(SUBPACKAGES)
    offenders = []
    folders = ("econav", *SUBPACKAGES, "tests", "hil_tests", "benchmarks")
    for path in (p for folder in folders for p in (ROOT / folder).rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        tree = ast.parse(path.read_text(), rel)
        for node in ast.walk(tree):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom) and node.level == 0
                else []
            )
            offenders += [f"{rel}:{node.lineno} {n}" for n in names if n.split(".")[0] in bare]
    assert offenders == []


def test_local_folders_named_like_ours_do_not_shadow_econav(tmp_path):
    (tmp_path / "controller.py").write_text("")
    for name in ("training", "protocol", "export"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("raise ImportError('the local folder was imported')")
    code = "import econav.controller.loop, econav.protocol.codec, econav.training.env, econav.export.validate"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr


def test_console_script_runs():
    exe = shutil.which("econav") or str(Path(sys.executable).with_name("econav"))
    out = subprocess.run([exe, "--help"], capture_output=True, text=True, check=True)
    assert "energy" in out.stdout and "oracle" in out.stdout and "terrain" in out.stdout


def test_ruff_is_clean():
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    if not Path(ruff).exists():
        pytest.fail("ruff is not installed: install the [dev] extra")
    for args in (["check", "."], ["format", "--check", "."]):
        out = subprocess.run([ruff, *args], capture_output=True, text=True, cwd=ROOT)
        assert out.returncode == 0, out.stdout + out.stderr


def test_mypy_is_clean():
    mypy = Path(sys.executable).with_name("mypy")
    if not mypy.exists():
        pytest.fail("mypy is not installed: install the [dev] extra")
    env = {**os.environ, "PATH": f"{mypy.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    out = subprocess.run(["bash", str(ROOT / ".ci" / "typecheck")], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stdout + out.stderr


def test_terrain_and_oracle_commands_write_pictures(tmp_path):
    from econav.cli import main

    assert main(["terrain", "--world", "forest", "--seed", "4", "--png", str(tmp_path / "t.png")]) == 0
    assert (
        main(
            [
                "oracle",
                "--world",
                "desert",
                "--objective",
                "ecem",
                "--png",
                str(tmp_path / "o.png"),
                "--csv",
                str(tmp_path / "r"),
            ]
        )
        == 0
    )
    for name in ("t.png", "o.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["energy", str(tmp_path / "r_min_energy.csv")]) == 0
