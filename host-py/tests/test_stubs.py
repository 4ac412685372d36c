"""The type stubs (``_native.pyi``) describe exactly what the extension module has."""

import ast
import subprocess
import sys
from pathlib import Path

import vla_corrector as vc
from vla_corrector import _native

STUBS = Path(vc.__file__).with_name("_native.pyi")


def test_stubs_match_the_module():
    tree = ast.parse(STUBS.read_text())
    stubbed = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            stubbed[node.name] = {n.name for n in node.body if isinstance(n, ast.FunctionDef)} - {"__init__"}
        elif isinstance(node, ast.FunctionDef):
            stubbed[node.name] = set()
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id != "F32":
            stubbed[node.target.id] = set()
    public = {name for name in dir(_native) if not name.startswith("_")}
    assert set(stubbed) == public
    for name, members in stubbed.items():
        actual = {m for m in dir(getattr(_native, name)) if not m.startswith("_")} if members else set()
        if isinstance(getattr(_native, name), type):
            assert members == actual, name
    # The package re-exports the whole extension module, and its own modules' names exist.
    assert public <= set(vc.__all__)
    assert all(hasattr(vc, name) for name in vc.__all__)
    assert (Path(vc.__file__).parent / "py.typed").exists()


def test_mypy_strict_accepts_a_usage_file():
    """``typing_usage.py`` (a user's code) type-checks with ``mypy --strict`` against the stubs."""
    usage = Path(__file__).with_name("typing_usage.py")
    result = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--no-incremental", "--cache-dir", "/dev/null", str(usage)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_mypy_strict_accepts_the_package(tmp_path):
    """Every module of the package (executor, guidance, LeRobot adapters, training, CLI) type-checks with
    ``mypy --strict``, against the stubs of the extension module: the installed package, found the way a
    user's mypy finds it (``-p``, from a directory of its own)."""
    result = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--no-incremental", "--cache-dir", "/dev/null", "-p", "vla_corrector"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Success" in result.stdout
