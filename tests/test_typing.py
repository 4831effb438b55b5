"""The stub mirrors the compiled module, and the package type-checks strictly."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="needs mypy (test extra)")


def test_stub_matches_the_compiled_module():
    out = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "shsph._core"],
        capture_output=True, text=True, check=False, cwd=ROOT / "tests",
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr


def test_package_is_strictly_typed():
    out = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", str(ROOT / "python" / "shsph")],
        capture_output=True, text=True, check=False, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr


def test_user_script_is_strictly_typed():
    """A script using the public API type-checks under --strict (the stub and
    py.typed reach a user), and a type error in one is caught."""
    script = ROOT / "tests" / "typing_user_script.py"
    out = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--no-incremental", str(script)],
        capture_output=True, text=True, check=False, cwd=ROOT / "tests",
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr


def test_user_script_type_errors_are_caught(tmp_path):
    bad = tmp_path / "bad_script.py"
    bad.write_text(
        "import shsph\n"
        "res = shsph.run(shsph.cases.centrifugal_thermite(), checkpoint_every='often')\n"
        "n: str = shsph.Operators([[0.0, 0.0]], 1.0).dim\n"
    )
    out = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--no-incremental", str(bad)],
        capture_output=True, text=True, check=False, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 1, out.stdout + out.stderr
    assert "checkpoint_every" in out.stdout
    assert (
        'Incompatible types in assignment (expression has type "int", variable has type "str")' in out.stdout
    )
