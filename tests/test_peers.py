"""The PySPH peer runner without PySPH: a missing interpreter gives an empty frame, results parse."""

from __future__ import annotations

import importlib.util
import json
import sys

import polars as pl
import pytest
from shsph import peers

HAS_PYSPH = importlib.util.find_spec("pysph") is not None


def test_bogus_interpreter_gives_an_empty_frame(tmp_path, capsys):
    frame = peers.pysph_sin_sin(resolutions=(5,), threads=(1,), python=str(tmp_path / "no-such-python"))
    assert frame.is_empty()
    assert dict(frame.schema) == peers.PYSPH_COLUMNS
    assert "no-such-python" in capsys.readouterr().err


@pytest.mark.skipif(HAS_PYSPH, reason="this interpreter has PySPH")
def test_no_pysph_anywhere_gives_an_empty_frame(monkeypatch, capsys):
    monkeypatch.delenv("SHSPH_PYSPH_PYTHON", raising=False)
    frame = peers.pysph_sin_sin(resolutions=(5,), threads=(1,))
    assert frame.is_empty()
    assert list(frame.columns) == list(peers.PYSPH_COLUMNS)
    assert "not installed" in capsys.readouterr().err


def test_result_line_parses():
    row = {"code": "pysph", "resolution": 25, "n": 676, "threads": 2, "dt": 5e-4, "steps": 98,
           "wall_time": 0.04, "compile_time": 12.0, "error_l2": 5.5e-3, "updates_per_s": 1.4e6,
           "status": "ok", "kernel": "cubic"}  # fmt: skip
    stdout = "Compiling code at: /somewhere\n" + peers._MARKER + json.dumps(row) + "\ntrailing noise\n"
    assert peers._parse_result(stdout) == row
    frame = peers._frame([row, {"code": "pysph", "resolution": 50, "threads": 1, "status": "error: x"}])
    assert dict(frame.schema) == peers.PYSPH_COLUMNS  # extra keys dropped, missing ones null
    assert frame["n"].to_list() == [676, None]
    assert frame["status"].to_list() == ["ok", "error: x"]


@pytest.mark.parametrize(
    "stdout", ["", "no marker here\n", peers._MARKER + "{not json\n", peers._MARKER + "[1]\n"]
)
def test_unparsable_output_is_none(stdout):
    assert peers._parse_result(stdout) is None


@pytest.mark.skipif(HAS_PYSPH, reason="this interpreter has PySPH")
def test_case_script_reports_a_missing_pysph_as_json():
    """The PySPH-side script, run by an interpreter without PySPH, still answers with a status."""
    row = peers._run_one(sys.executable, 5, 1, 0.05, "cubic", timeout=120)
    assert row["status"].startswith("error:")
    assert "pysph" in row["status"].lower()
    assert peers._frame([row]).height == 1


def test_frame_of_nothing_has_the_columns():
    assert peers._frame([]).schema == pl.Schema(peers.PYSPH_COLUMNS)
