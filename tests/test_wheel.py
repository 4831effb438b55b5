"""Packaging: the abi3 wheel installs into a fresh virtualenv on a machine
without cargo or rustc, and its commands work; the sdist builds.

``SHSPH_WHEEL=path/to/shsph-*.whl`` reuses a built wheel; otherwise the test
runs ``maturin build --release`` (seconds when target/ is warm from
``maturin develop --release``; about 2.5 min from scratch on a 2-core VM with
the release profile's fat LTO).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tarfile
import tomllib
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VERSION = tomllib.loads((ROOT / "Cargo.toml").read_text())["package"]["version"]

pytestmark = pytest.mark.slow


def _maturin() -> list[str]:
    exe = shutil.which("maturin")
    if exe is None:
        pytest.skip("maturin is not installed (pip install maturin), and SHSPH_WHEEL is not set")
    return [exe]


def _no_rust_path() -> str:
    """PATH without any directory that holds cargo or rustc."""
    keep = [
        d
        for d in os.environ.get("PATH", "").split(os.pathsep)
        if d and not any(Path(d, tool).exists() for tool in ("cargo", "rustc"))
    ]
    return os.pathsep.join(keep)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    given = os.environ.get("SHSPH_WHEEL")
    if given:
        return Path(given)
    out = tmp_path_factory.mktemp("wheels")
    res = subprocess.run(
        [*_maturin(), "build", "--release", "-o", str(out)],
        cwd=ROOT, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    (found,) = out.glob("shsph-*.whl")
    return found


def test_wheel_is_abi3_and_runs_without_cargo(wheel, tmp_path):
    assert re.fullmatch(rf"shsph-{re.escape(VERSION)}-cp311-abi3-[\w.]+\.whl", wheel.name), wheel.name
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True, system_site_packages=False, clear=True)
    bindir = env_dir / ("Scripts" if sys.platform == "win32" else "bin")
    py = bindir / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join([str(bindir), _no_rust_path()])
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    assert shutil.which("cargo", path=env["PATH"]) is None
    assert shutil.which("rustc", path=env["PATH"]) is None

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, check=False)

    res = run(str(py), "-m", "pip", "install", "--quiet", str(wheel))
    assert res.returncode == 0, res.stdout + res.stderr
    # the core install pulls only numpy and polars (and what they pull)
    res = run(str(py), "-m", "pip", "list", "--format=freeze")
    names = {line.split("==")[0].lower().replace("_", "-") for line in res.stdout.split()}
    assert {"shsph", "numpy", "polars"} <= names
    assert not names & {"matplotlib", "scipy", "dask", "hypothesis", "pytest", "maturin"}, names
    res = run(str(py), "-c", "import shsph, sys; print(shsph.__version__, shsph.__file__)")
    assert res.returncode == 0, res.stderr
    version, where = res.stdout.split()
    assert version == VERSION
    assert str(env_dir) in where  # the installed copy, not the source tree
    res = run(str(py), "-m", "shsph", "--help")
    assert res.returncode == 0, res.stderr
    assert "paper" in res.stdout
    out = tmp_path / "paper"
    res = run(str(bindir / "shsph"), "paper", "--out", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "matplotlib is not installed" in res.stdout  # figures need the plot extra
    assert (out / "history.parquet").stat().st_size > 100_000
    assert "infiltration_depth" in (out / "summary.csv").read_text()


def test_sdist_builds(tmp_path):
    res = subprocess.run(
        [*_maturin(), "sdist", "-o", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, check=False
    )
    assert res.returncode == 0, res.stdout + res.stderr
    (sdist,) = tmp_path.glob(f"shsph-{VERSION}.tar.gz")
    with tarfile.open(sdist) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    for needed in (
        "Cargo.toml", "Cargo.lock", "pyproject.toml", "README.md", "rust/src/lib.rs",
        "rust/src/python/mod.rs", "python/shsph/__init__.py", "python/shsph/_core.pyi",
        "python/shsph/py.typed",
    ):  # fmt: skip
        assert needed in names, needed
