"""The ``shsph`` command line (also ``python -m shsph``)."""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import polars as pl

import shsph
from shsph.errors import InputError, ShsphError

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="shsph",
        description="MSPH solver for centrifugally assisted combustion synthesis.",
    )
    p.add_argument("--version", action="version", version=f"shsph {shsph.__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    paper = sub.add_parser("paper", help="the seed paper's study: three sizes, iron and alumina")
    paper.add_argument("--out", type=Path, required=True, help="output directory")
    paper.add_argument(
        "--viscosity", default="literature", choices=["literature", "paper", "paper_literal"],
        help="viscosity parameter set (default: literature)",
    )  # fmt: skip
    paper.add_argument("--integrator", default="forward_euler", choices=["forward_euler", "exponential"])
    paper.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    paper.add_argument("--t-end", type=float, default=3.0, help="simulated time, s (default 3)")
    paper.add_argument("--dt", type=float, default=1e-6, help="time step, s (default 1e-6)")
    _long_run_options(paper)

    runp = sub.add_parser("run", help="run a case described in a TOML file")
    runp.add_argument("case", type=Path, help="CASE.toml (schema in README.md)")
    runp.add_argument("--out", type=Path, required=True, help="output directory")
    runp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    _long_run_options(runp)

    swp = sub.add_parser("sweep", help="a parameter study: a case and a [grid] of values, every combination")
    swp.add_argument("sweep", type=Path, help="SWEEP.toml: a case (schema in README.md) and a [grid] table")
    swp.add_argument("--out", type=Path, required=True, help="output directory (hive layout; resumes)")
    swp.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler (tcp://host:8786) to run on")
    swp.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    swp.add_argument("--no-figures", action="store_true", help="skip sweep.png")
    swp.add_argument("--no-progress", action="store_true", help="no progress bar")

    demo = sub.add_parser("demo", help="the MSPH operators on the built-in jittered-lattice case")
    demo.add_argument("--out", type=Path, help="also write demo.csv into this directory")

    bench = sub.add_parser("bench", help="benchmarks (commands, not tests)")
    which = bench.add_subparsers(dest="suite", required=True)
    core = which.add_parser("core", help="stencil build and Laplacian apply throughput")
    core.add_argument("--out", type=Path, help="write core.csv into this directory")
    core.add_argument(
        "--sizes",
        default="1e4,1e5,1e6",
        help="particle counts, comma-separated (default 1e4,1e5,1e6)",
    )
    core.add_argument("--threads", default="1,2", help="thread counts (default 1,2)")
    core.add_argument("--repeats", type=int, default=5, help="runs per figure; the median is kept")
    spd = which.add_parser("speed", help="N over decades against the NumPy/SciPy baseline, the paper study")
    spd.add_argument("--out", type=Path, required=True, help="write the CSVs and speed.png here")
    spd.add_argument("--sizes", default="1e3,1e4,1e5,1e6", help="particle counts (add 1e7 for the largest)")
    spd.add_argument("--threads", default="1,2", help="thread counts (default 1,2)")
    spd.add_argument("--repeats", type=int, default=3, help="runs per figure; the median is kept")
    spd.add_argument(
        "--baseline-max",
        type=float,
        default=1e6,
        help="largest N the NumPy baseline builds its own stencil at (default 1e6: ~40 s and 10 GB there)",
    )
    spd.add_argument(
        "--min-time",
        type=float,
        default=1.0,
        help="repeat a figure's runs (up to 25) until they took this many seconds in all (default 1.0)",
    )
    spd.add_argument(
        "--pysph-python", help="interpreter with PySPH (default: $SHSPH_PYSPH_PYTHON, else this one)"
    )
    spd.add_argument(
        "--pysph-resolutions", default="25,50,100", help="PySPH sin-sin resolutions (default 25,50,100)"
    )
    spd.add_argument("--skip", default="", help="comma-separated parts to skip: bessel,pysph,paper,shuffled")
    bsw = which.add_parser("sweep", help="a sweep of paper scenes on local workers against a loop")
    bsw.add_argument("--runs", type=int, default=64, help="scenes (default 64)")
    bsw.add_argument("--workers", type=int, default=2, help="workers (default 2)")
    bsw.add_argument(
        "--executor",
        default="process,thread,warm",
        help="comma-separated: process (a new local pool: spawned processes), thread "
        "(a ThreadPoolExecutor in this process; the solver releases the GIL), warm (the default "
        "pool kept from an earlier sweep, started before the clock); default all three",
    )
    bsw.add_argument("--repeats", type=int, default=1)
    bsw.add_argument(
        "--dt", type=float, default=1e-6, help="forward-Euler step, s (default 1e-6, the paper's: 3e6 steps)"
    )
    bsw.add_argument("--out", type=Path, help="write sweep.csv into this directory")
    bsw.add_argument(
        "--no-files",
        action="store_true",
        help="sweep without writing histories and statuses (the loop's work: solve and summary)",
    )
    acc = which.add_parser("accuracy", help="error against exact solutions beside wall time")
    acc.add_argument("--out", type=Path, required=True, help="write accuracy.csv and accuracy.png here")
    acc.add_argument("--resolutions", default="10,20,40,80", help="cells per unit length")
    return p


INTERRUPTED = 130  # exit status after Ctrl-C (128 + SIGINT), partial outputs written


def _long_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--checkpoint-every", metavar="N|Ss",
        help="write a checkpoint every N steps, or every S seconds with a suffix s (e.g. 60s)",
    )  # fmt: skip
    p.add_argument("--checkpoint", type=Path, help="checkpoint file (default OUT/checkpoint.npz)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint if there is one")


def _checkpoint_every(text: str | None) -> int | float | None:
    if text is None:
        return None
    try:
        return float(text[:-1]) if text.endswith("s") else int(text)
    except ValueError:
        raise InputError(
            f"--checkpoint-every: {text!r}; expected a number of steps (100000) or seconds (60s)",
            "checkpoint_every",
        ) from None


def _show(frame: pl.DataFrame) -> None:
    with pl.Config(tbl_rows=-1, tbl_cols=-1, tbl_width_chars=200, fmt_float="mixed"):
        print(frame)


def _run_scene(args: argparse.Namespace) -> int:
    from shsph.cases import centrifugal_thermite
    from shsph.config import load_scene
    from shsph.run import run

    if args.command == "paper":
        scene = centrifugal_thermite(
            viscosity=args.viscosity, integrator=args.integrator, t_end=args.t_end, dt=args.dt
        )
    else:
        scene = load_scene(args.case)
    for note in scene.notes:
        print(f"note: {note}")
    every = _checkpoint_every(args.checkpoint_every)
    checkpoint = args.checkpoint
    if checkpoint is None and (every is not None or args.resume):
        checkpoint = args.out / "checkpoint.npz"
    print(f"running {scene.steps} steps of {scene.dt:g} s", flush=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the interruption is reported below
        result = run(scene, checkpoint=checkpoint, checkpoint_every=every, resume=args.resume)
    figures = not args.no_figures
    if figures:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("matplotlib is not installed (pip install 'shsph[plot]'): no figures")
            figures = False
    written = result.write(args.out, figures=figures)
    _show(result.summary)
    d = result.diagnostics
    print(f"{d['steps']} steps of {d['dt']:g} s in {d['wall_time']:.2f} s; wrote:")
    for path in written:
        print(f"  {path}")
    if result.partial:
        print(
            f"shsph: interrupted at step {d['steps']} of {scene.steps}: the outputs are partial "
            "(summary.csv column partial, history.parquet metadata shsph.partial)",
            file=sys.stderr,
        )
        return INTERRUPTED
    return 0


def _speed(args: argparse.Namespace) -> None:
    """``shsph bench speed``: every part of the harness, CSVs, the plot and the targets."""
    from shsph import bench, speed

    skip = {s for s in args.skip.split(",") if s}
    sizes = [int(float(s)) for s in args.sizes.split(",")]
    threads = [int(t) for t in args.threads.split(",")]
    bandwidth = {t: speed.read_bandwidth(t) for t in threads}
    print("read bandwidth: " + ", ".join(f"{b / 1e9:.1f} GB/s on {t}" for t, b in bandwidth.items()))
    scale = speed.scaling(
        sizes=sizes,
        threads=threads,
        repeats=args.repeats,
        min_time=args.min_time,
        baseline_max=int(args.baseline_max),
    )
    _show(scale)
    print(f"wrote {bench.write(scale, args.out, 'speed')}")
    bessel = pysph = paper = None
    bessel_runs = pysph_runs = None
    if "bessel" not in skip:
        bessel_runs, bessel = speed.bessel_race(repeats=args.repeats, min_time=args.min_time)
        _show(bessel)
        print(f"wrote {bench.write(bessel_runs, args.out, 'bessel_race')}")
        print(f"wrote {bench.write(bessel, args.out, 'bessel_summary')}")
    if "pysph" not in skip:
        res = [int(r) for r in args.pysph_resolutions.split(",")]
        pysph_runs, pysph = speed.pysph_race(res, threads, python=args.pysph_python)
        if pysph.height:
            _show(pysph)
            print(f"wrote {bench.write(pysph_runs, args.out, 'pysph_race')}")
            print(f"wrote {bench.write(pysph, args.out, 'pysph_summary')}")
        else:
            print("PySPH comparison skipped (see the reason above)")
    if "shuffled" not in skip:
        # the two largest sizes from 1e4 up (or the largest one)
        big = [s for s in sizes if s >= 10_000][-2:] or sizes[-1:]
        order = speed.shuffled(sizes=big, repeats=args.repeats, min_time=args.min_time)
        _show(order)
        print(f"wrote {bench.write(order, args.out, 'shuffled')}")
    if "paper" not in skip:
        paper = bench.paper_timing(repeats=args.repeats)
        _show(paper)
        print(f"wrote {bench.write(paper, args.out, 'paper')}")
    goals = speed.targets(scale, bandwidth, bessel, pysph, paper)
    _show(goals)
    print(f"wrote {bench.write(goals, args.out, 'targets')}")
    try:
        speed.plot(scale, bessel_runs, pysph_runs, args.out / "speed.png")
        print(f"wrote {args.out / 'speed.png'}")
    except ImportError as exc:
        print(exc)


def _sweep(args: argparse.Namespace) -> int:
    import warnings

    from shsph.sweep import load_sweep, sweep

    scene, grid = load_sweep(args.sweep)
    runs = 1
    for values in grid.values():
        runs *= len(values)
    print(f"sweep: {runs} runs over {', '.join(grid)}")
    client: Any = None
    if args.scheduler is not None:
        try:
            distributed: Any = importlib.import_module("dask.distributed")
        except ImportError:
            print("shsph: error: --scheduler needs dask: pip install 'shsph[dask]'", file=sys.stderr)
            return 2
        client = distributed.Client(args.scheduler)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            frame = sweep(
                scene, grid, out=args.out, client=client, workers=args.workers, progress=not args.no_progress
            )
    finally:
        if client is not None:
            client.close()
    interrupted = any("sweep interrupted" in str(w.message) for w in caught)
    status = frame["status"].value_counts().sort("status")
    print(", ".join(f"{n} {s}" for s, n in status.iter_rows()))
    for run, error in frame.filter(pl.col("status") == "failed").select("run", "error").iter_rows():
        print(f"  run {run} failed: {error}")
    print(f"wrote {args.out}/**/history.parquet, {args.out / 'summary.csv'}, {args.out / 'summary.arrow'}")
    if not args.no_figures and frame["status"].eq("ok").any():
        try:
            import matplotlib.pyplot as plt

            from shsph import plot

            plt.close(plot.sweep(frame, args.out / "sweep.png"))
            print(f"wrote {args.out / 'sweep.png'}")
        except ImportError:
            print("matplotlib is not installed (pip install 'shsph[plot]'): no figures")
    if interrupted:
        print("interrupted: run the same command again to finish the sweep", file=sys.stderr)
        return 130
    return 1 if frame["status"].eq("failed").any() else 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    status = 0
    try:
        if args.command in ("paper", "run"):
            status = _run_scene(args)
        elif args.command == "sweep":
            return _sweep(args)
        elif args.command == "demo":
            from shsph.demo import operators_demo

            frame = operators_demo()
            _show(frame)
            if args.out is not None:
                from shsph.bench import write

                print(f"wrote {write(frame, args.out, 'demo')}")
        elif args.command == "bench":
            from shsph import bench

            print(f"machine: {bench.machine()}")
            if args.suite == "speed":
                _speed(args)
            elif args.suite == "sweep":
                from shsph.sweep_bench import overhead_benchmark

                kinds = [k.strip() for k in args.executor.split(",") if k.strip()]
                frame = pl.concat(
                    [
                        overhead_benchmark(
                            runs=args.runs,
                            workers=args.workers,
                            repeats=args.repeats,
                            dt=args.dt,
                            executor=k,
                            files=not args.no_files,
                        )
                        for k in kinds
                    ]
                )
                _show(frame)
                if args.out is not None:
                    print(f"wrote {bench.write(frame, args.out, 'sweep')}")
            elif args.suite == "accuracy":
                res = [int(r) for r in args.resolutions.split(",")]
                frame = bench.accuracy(resolutions=res)
                _show(frame.drop("status"))
                failed = frame.filter(pl.col("status") != "ok").select(
                    "case", "laplacian", "integrator", "resolution", "status"
                )
                if failed.height:
                    _show(failed)
                summary = bench.time_to_error(frame)
                _show(summary)
                print(f"wrote {bench.write(frame, args.out, 'accuracy')}")
                print(f"wrote {bench.write(summary, args.out, 'accuracy_summary')}")
                bench.plot_accuracy(frame, args.out / "accuracy.png")
                print(f"wrote {args.out / 'accuracy.png'}")
                from shsph import validation

                settle = pl.concat([validation.settling(varying=False), validation.settling(varying=True)])
                _show(settle)
                print(f"wrote {bench.write(settle, args.out, 'settling')}")
                quad = validation.quadratic()
                _show(quad)
                print(f"wrote {bench.write(quad, args.out, 'quadratic')}")
            else:
                sizes = [int(float(s)) for s in args.sizes.split(",")]
                threads = [int(t) for t in args.threads.split(",")]
                frame = bench.core(sizes=sizes, threads=threads, repeats=args.repeats)
                _show(frame)
                if args.out is not None:
                    print(f"wrote {bench.write(frame, args.out, 'core')}")
    except ShsphError as exc:
        print(f"shsph: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("shsph: interrupted (nothing more was written)", file=sys.stderr)
        return INTERRUPTED
    return status
