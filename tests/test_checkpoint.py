"""Checkpoints: written atomically, resumed bit for bit, refused for another scene."""

from __future__ import annotations

import sys
import types

import numpy as np
import polars as pl
import pytest
import shsph

run_module = sys.modules["shsph.run"]


def _bits(frame: pl.DataFrame) -> dict[str, np.ndarray]:
    """Every column as raw bytes (floats compared by their bits, NaN included)."""
    out = {}
    for name in frame.columns:
        col = frame[name]
        out[name] = col.to_numpy().view(np.uint8) if col.dtype == pl.Float64 else col.to_numpy()
    return out


def assert_bitwise_equal(a: pl.DataFrame, b: pl.DataFrame) -> None:
    assert a.columns == b.columns
    assert a.height == b.height
    ba, bb = _bits(a), _bits(b)
    for name in a.columns:
        assert np.array_equal(ba[name], bb[name]), name


class _StopAt:
    """A stand-in for shsph._core that raises KeyboardInterrupt once the run
    has passed ``step`` (as Ctrl-C between two chunks would)."""

    def __init__(self, real: types.ModuleType, step: int) -> None:
        outer = self

        class Simulation:
            def __init__(self, *args: object, **kwargs: object) -> None:
                self._sim = real.Simulation(*args, **kwargs)

            def __getattr__(self, name: str) -> object:
                return getattr(self._sim, name)

            def advance(self, n: int) -> bool:
                if self._sim.step >= outer.step:
                    raise KeyboardInterrupt
                return self._sim.advance(n)

        self.Simulation = Simulation
        self.step = step


def interrupted(monkeypatch, scene, step, **kwargs):
    monkeypatch.setattr(run_module, "_core", _StopAt(run_module._core, step))
    with pytest.warns(RuntimeWarning, match="interrupted"):
        res = shsph.run(scene, **kwargs)
    monkeypatch.undo()
    return res


@pytest.mark.parametrize("temperature", ["prescribed", "solved"])
def test_resume_after_interrupt_is_bit_for_bit(tmp_path, monkeypatch, temperature):
    extra = {"temperature": "solved"} if temperature == "solved" else {}
    scene = shsph.cases.centrifugal_thermite(t_end=0.15, **extra)
    full = shsph.run(scene)
    ck = tmp_path / "run.npz"
    part = interrupted(monkeypatch, scene, 61_234, checkpoint=ck)
    assert part.partial
    assert 61_234 <= part.diagnostics["steps"] < scene.steps
    assert ck.exists()
    # the partial history is the uninterrupted one up to its last output
    assert_bitwise_equal(part.history, full.history.head(part.history.height))
    resumed = shsph.run(scene, checkpoint=ck, resume=True)
    assert not resumed.partial
    assert resumed.diagnostics["resumed_from_step"] == part.diagnostics["steps"]
    assert resumed.diagnostics["rebuilds"] == full.diagnostics["rebuilds"]
    assert_bitwise_equal(resumed.history, full.history)
    assert resumed.summary.equals(full.summary)
    if temperature == "solved":
        assert resumed.diagnostics["energy"] == full.diagnostics["energy"]


def test_periodic_checkpoints_and_resume_twice(tmp_path, monkeypatch):
    scene = shsph.cases.centrifugal_thermite(t_end=0.1, integrator="exponential", dt=1e-5)
    full = shsph.run(scene)
    ck = tmp_path / "deep" / "ck.npz"
    seen = []
    real_write = run_module._write_checkpoint

    def spy(path, sim, fingerprint):
        seen.append(sim.step)
        real_write(path, sim, fingerprint)

    monkeypatch.setattr(run_module, "_write_checkpoint", spy)
    res = shsph.run(scene, checkpoint=ck, checkpoint_every=3000)
    assert seen == [3000, 6000, 9000, 10000]  # at exact multiples, then the end
    assert_bitwise_equal(res.history, full.history)
    monkeypatch.undo()
    # interrupted twice, resumed twice
    interrupted(monkeypatch, scene, 2500, checkpoint=ck, checkpoint_every=1000)
    interrupted(monkeypatch, scene, 7100, checkpoint=ck, resume=True, checkpoint_every=1000)
    final = shsph.run(scene, checkpoint=ck, resume=True)
    assert_bitwise_equal(final.history, full.history)
    # a finished checkpoint resumes to the finished run at once
    again = shsph.run(scene, checkpoint=ck, resume=True)
    assert again.diagnostics["resumed_from_step"] == scene.steps
    assert_bitwise_equal(again.history, full.history)
    assert not list(ck.parent.glob(".*tmp"))  # no temporary file left behind


@pytest.fixture
def python_sigint():
    """Python's own SIGINT handler, as in an interactive session (a process
    started from a background job, as CI may be, inherits SIGINT ignored)."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_just_after_the_temporary_file_is_opened(tmp_path, monkeypatch, python_sigint):
    """A SIGINT that reaches Python right after the checkpoint's temporary file
    was created (before the code that would remove it on error) is held until
    the checkpoint is written whole: the run stops there, partial, with a
    complete checkpoint that resumes to the uninterrupted run, and no
    temporary file left behind."""
    import os
    import signal

    scene = shsph.cases.centrifugal_thermite(t_end=0.01)
    full = shsph.run(scene)
    ck = tmp_path / "c.npz"
    real_open, fired = os.open, []

    def open_then_sigint(path, *args, **kwargs):
        fd = real_open(path, *args, **kwargs)
        if str(path).endswith(".tmp") and not fired:
            fired.append(path)
            signal.raise_signal(signal.SIGINT)  # Python's handler runs as this call returns
        return fd

    monkeypatch.setattr(os, "open", open_then_sigint)
    with pytest.warns(RuntimeWarning, match="interrupted at step 3000"):
        res = shsph.run(scene, checkpoint=ck, checkpoint_every=3000)
    monkeypatch.undo()
    assert fired
    assert res.partial
    assert not list(tmp_path.glob(".*tmp"))
    with np.load(ck, allow_pickle=False) as npz:
        assert "meta" in npz.files
    final = shsph.run(scene, checkpoint=ck, resume=True)
    assert final.diagnostics["resumed_from_step"] == 3000
    assert_bitwise_equal(final.history, full.history)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("maker", ["mkdtemp", "mkstemp"])
def test_ctrl_c_just_after_a_temporary_name_is_made(tmp_path, monkeypatch, maker, python_sigint):
    """The same moment for ``Result.write``'s temporary directory and the
    sweep's atomic writes (``tempfile.mkdtemp`` / ``mkstemp``): Ctrl-C stops
    the write and nothing temporary is left behind."""
    import functools
    import signal
    import tempfile

    sweep_module = sys.modules["shsph.sweep"]
    result = shsph.run(shsph.cases.centrifugal_thermite(t_end=0.002))
    real = getattr(tempfile, maker)

    def make_then_sigint(*args, **kwargs):
        made = real(*args, **kwargs)
        signal.raise_signal(signal.SIGINT)
        return made

    if maker == "mkdtemp":
        write = functools.partial(result.write, tmp_path, figures=False)
    else:
        write = functools.partial(sweep_module._write_json, tmp_path / "doc.json", {"a": 1})
    monkeypatch.setattr(tempfile, maker, make_then_sigint)
    with pytest.raises(KeyboardInterrupt):
        write()
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


def test_seconds_interval(tmp_path, monkeypatch):
    scene = shsph.cases.centrifugal_thermite(t_end=0.05)
    seen = []
    real_write = run_module._write_checkpoint
    monkeypatch.setattr(
        run_module, "_write_checkpoint", lambda p, s, f: (seen.append(s.step), real_write(p, s, f))
    )
    shsph.run(scene, checkpoint=tmp_path / "c.npz", checkpoint_every=1e-9)
    assert len(seen) > 2  # after (nearly) every chunk, and at the end
    assert seen[-1] == scene.steps
    assert seen == sorted(seen)


def test_missing_checkpoint_starts_from_zero(tmp_path):
    scene = shsph.cases.centrifugal_thermite(t_end=0.01)
    res = shsph.run(scene, checkpoint=tmp_path / "none.npz", resume=True)
    assert res.diagnostics["resumed_from_step"] == 0
    assert (tmp_path / "none.npz").exists()


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"dt": 2e-6}, "dt"),
        ({"t_end": 0.03}, "t_end"),
        ({"g_level": 200.0}, "spin"),
        ({"kernel": "wendland_c2"}, "kernel"),
        ({"integrator": "exponential"}, "integrator"),
        ({"sizes": ["dp1", "dp2"]}, "particles.diameter"),
        ({"peak_temperature": 3000.0}, "temperature.temperature"),
        ({"viscosity": "paper"}, "materials.viscosity"),
    ],
)
def test_resume_refuses_another_scene(tmp_path, change, field):
    ck = tmp_path / "c.npz"
    shsph.run(shsph.cases.centrifugal_thermite(t_end=0.02), checkpoint=ck)
    other = shsph.cases.centrifugal_thermite(**({"t_end": 0.02} | change))
    with pytest.raises(shsph.InputError, match="differs from the scene checkpoint") as info:
        shsph.run(other, checkpoint=ck, resume=True)
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}:")


def test_resume_refuses_solved_against_prescribed(tmp_path):
    ck = tmp_path / "c.npz"
    shsph.run(shsph.cases.centrifugal_thermite(t_end=0.02), checkpoint=ck)
    with pytest.raises(shsph.InputError) as info:
        shsph.run(
            shsph.cases.centrifugal_thermite(t_end=0.02, temperature="solved"), checkpoint=ck, resume=True
        )
    assert info.value.field.startswith("temperature")


def test_corrupt_or_foreign_checkpoint(tmp_path):
    scene = shsph.cases.centrifugal_thermite(t_end=0.02)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(shsph.InputError, match="cannot read") as info:
        shsph.run(scene, checkpoint=bad, resume=True)
    assert info.value.field == "checkpoint"
    ck = tmp_path / "c.npz"
    shsph.run(scene, checkpoint=ck)
    with np.load(ck) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = str(arrays["meta"]).replace('"version": "', '"version": "0.0.0-')
    np.savez(tmp_path / "old.npz", **(arrays | {"meta": np.array(meta)}))
    with pytest.raises(shsph.InputError, match=r"written by shsph 0\.0\.0-") as info:
        shsph.run(scene, checkpoint=tmp_path / "old.npz", resume=True)
    assert info.value.field == "checkpoint"
    # a state array of the wrong length: refused by the core, naming it
    np.savez(tmp_path / "short.npz", **(arrays | {"r": arrays["r"][:-1]}))
    with pytest.raises(shsph.InputError, match=r"state\.r") as info:
        shsph.run(scene, checkpoint=tmp_path / "short.npz", resume=True)
    assert info.value.field == "state.r"
    np.savez(tmp_path / "nan.npz", **(arrays | {"r_built": np.full_like(arrays["r_built"], np.nan)}))
    with pytest.raises(shsph.InputError, match=r"state\.r_built\[0\]"):
        shsph.run(scene, checkpoint=tmp_path / "nan.npz", resume=True)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"checkpoint_every": 10}, "checkpoint_every"),
        ({"resume": True}, "resume"),
        ({"checkpoint": "x.npz", "checkpoint_every": 0}, "checkpoint_every"),
        ({"checkpoint": "x.npz", "checkpoint_every": -1.0}, "checkpoint_every"),
        ({"checkpoint": "x.npz", "checkpoint_every": float("nan")}, "checkpoint_every"),
        ({"checkpoint": "x.npz", "checkpoint_every": True}, "checkpoint_every"),
        ({"checkpoint": "x.npz", "resume": "yes"}, "resume"),
        ({"threads": 0}, "threads"),
    ],
)
def test_bad_options(tmp_path, monkeypatch, kwargs, field):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(shsph.InputError) as info:
        shsph.run(shsph.cases.centrifugal_thermite(t_end=0.01), **kwargs)
    assert info.value.field == field
    assert field in str(info.value)
    assert not (tmp_path / "x.npz").exists()


def test_core_state_round_trip():
    from shsph import _core
    from shsph.run import _plan

    scene = shsph.cases.centrifugal_thermite(t_end=0.01)
    a = _core.Simulation(**_plan(scene))
    a.advance(4321)
    b = _core.Simulation(**_plan(scene))
    b.set_state(a.get_state())
    assert b.step == 4321
    a.advance(10**9)
    b.advance(10**9)
    for k, v in a.columns().items():
        assert v.tobytes() == b.columns()[k].tobytes(), k
    with pytest.raises(shsph.InputError, match=r"state\.step"):
        b.set_state({k: v for k, v in a.get_state().items() if k != "step"})
    bad = a.get_state() | {"step": 10**9}
    with pytest.raises(shsph.InputError, match=r"state\.step: 1000000000 but the run has"):
        b.set_state(bad)
    bad = a.get_state() | {"arrested": np.zeros(3)}
    with pytest.raises(shsph.InputError, match=r"state\.arrested: expected a 1-D bool array"):
        b.set_state(bad)


def _shuffled_thermal_cloud(scene):
    """``scene`` with its solved thermal cloud's particles listed in a random order."""
    import dataclasses

    prob = scene.temperature.problem
    n = len(prob.points)
    perm = np.random.default_rng(3).permutation(n)

    def shuffle(v):
        a = np.asarray(v)
        return a[perm] if a.ndim >= 1 and a.shape[0] == n else v

    fields = {f.name: shuffle(getattr(prob, f.name)) for f in dataclasses.fields(prob) if f.name != "note"}
    problem = dataclasses.replace(prob, **fields)
    return dataclasses.replace(scene, temperature=dataclasses.replace(scene.temperature, problem=problem))


def test_a_shuffled_thermal_cloud_runs_and_resumes_to_the_same_bits(tmp_path, monkeypatch):
    # the heat solver renumbers its particles internally; the coupled run,
    # its energy balance and a resumed run must not see the input's order
    scene = shsph.cases.centrifugal_thermite(t_end=0.15, temperature="solved")
    shuffled = _shuffled_thermal_cloud(scene)
    full = shsph.run(scene)
    same = shsph.run(shuffled)
    assert_bitwise_equal(same.history, full.history)
    assert same.diagnostics["energy"] == full.diagnostics["energy"]
    ck = tmp_path / "run.npz"
    part = interrupted(monkeypatch, shuffled, 61_234, checkpoint=ck)
    assert part.partial
    resumed = shsph.run(shuffled, checkpoint=ck, resume=True)
    assert_bitwise_equal(resumed.history, full.history)
    assert resumed.diagnostics["energy"] == full.diagnostics["energy"]
