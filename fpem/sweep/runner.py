"""Run a sweep: execute the variants (serially, in local processes or on a Dask cluster),
then write the table (Parquet and CSV), the plots and ``sweep.json`` into one folder.

The executors run the same function (:func:`fpem.sweep.outputs.evaluate_variant`) on the
same arguments, so the table is the same whichever runs it; rows are in variant order.
The output folder is written complete or not at all (a temporary folder beside it is moved
into place at the end).  Progress lines go to stderr.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing
import os
import shutil
import signal
import sys
import time as _time
import uuid
from pathlib import Path

import numpy as np

from fpem.schema import key_unit
from fpem.definition import Engine
from fpem.errors import UsageError
from fpem.outputs import json_text, make_temp_dir, replace_folder
from fpem.sweep.design import Design, check_keys
from fpem.sweep.outputs import OUTPUTS, SweepTask, evaluate_variant

__all__ = ["run_sweep", "execute", "table_columns", "write_outputs", "estimate", "check_size"]

#: Memory a variant takes in this process, bytes: its point (about 0.2 kB), its row as it
#: comes back from a worker (17 outputs: about 1.1 kB), its future and the table's columns;
#: measured 0.2 + 1.1 kB with tracemalloc, rounded up to cover the rest.
BYTES_PER_VARIANT = 4096
#: CPU seconds of one variant: ``--steady`` measured 3.4-4.3 s (thesis_i4, 150 rad/s, on a
#: loaded 2-core machine); a scenario 3-20 s once the kernels are compiled.
SECONDS_PER_VARIANT = {"steady": 3.0, "scenario": 10.0}
#: The longest sweep started without ``--force``, s.
MAX_SECONDS = 24 * 3600.0


def _available_memory() -> int | None:
    """Bytes the system can give without swapping (MemAvailable), None when unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _size_text(n: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def _time_text(s: float) -> str:
    for unit, scale in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600),
                        ("min", 60)):
        if s >= scale:
            return f"{s / scale:.3g} {unit}"
    return f"{s:.0f} s"


def estimate(n: int, mode: str, workers: int) -> tuple[float, float]:
    """``(bytes, seconds)`` a sweep of ``n`` variants takes in ``mode`` on ``workers``
    processes (rough: :data:`BYTES_PER_VARIANT`, :data:`SECONDS_PER_VARIANT`)."""
    return (float(n) * BYTES_PER_VARIANT,
            float(n) * SECONDS_PER_VARIANT[mode] / max(1, min(workers, n)))


def check_size(n: int, mode: str, workers: int, force: bool = False) -> str:
    """The line that states the sweep's size; UsageError when it cannot fit (more memory than
    the machine has free, or longer than :data:`MAX_SECONDS`) and ``force`` is false."""
    need, seconds = estimate(n, mode, workers)
    line = (f"{n} variant{'s' if n != 1 else ''}, about {_size_text(need)} of memory and "
            f"{_time_text(seconds)} on {min(workers, n)} process"
            f"{'es' if min(workers, n) != 1 else ''}")
    free = _available_memory()
    too_big = free is not None and need > free
    if (too_big or seconds > MAX_SECONDS) and not force:
        why = (f"more memory than the {_size_text(free)} free" if too_big
               else f"longer than {MAX_SECONDS / 3600:g} h")
        raise UsageError(f"sweep: {line}: {why}; use fewer values per --param (or a "
                         "--random design), or --force to start it anyway")
    return line


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class _Progress:
    def __init__(self, total: int, label: str, enabled: bool):
        self.total, self.label, self.enabled = total, label, enabled
        self.done = self.failed = 0
        self.start = self.last = _time.perf_counter()

    def update(self, row: dict) -> None:
        self.done += 1
        self.failed += row.get("status") != "ok"
        now = _time.perf_counter()
        if self.enabled and (now - self.last > 2.0 or self.done == self.total):
            self.last = now
            rate = self.done / max(now - self.start, 1e-9)
            _log(f"sweep [{self.label}]: {self.done}/{self.total} variants done "
                 f"({self.failed} failed), {rate:.2f} variants/s")


def _failed(index: int, values: dict, exc: BaseException) -> dict:
    return {"variant": index, **values, "status": "failed",
            "error": f"{type(exc).__name__}: {exc}".strip(), "eval_time_s": math.nan}


def execute(task: SweepTask, design: Design, *, scheduler: str | None = None,
            workers: int | None = None, progress: bool = True) -> list[dict]:
    """Evaluate every variant of ``design``; one row per variant, in variant order.

    Parameters
    ----------
    task : SweepTask
    design : Design
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``) or a
        ``distributed.Client`` to run on; default: local processes.
    workers : int, optional
        Local processes (default ``os.cpu_count()``); 1 runs in this process.
    progress : bool
        Progress lines on stderr.
    """
    points = [dict(p) for p in design.points]
    if scheduler is not None:
        return _execute_dask(task, points, scheduler, progress)
    workers = workers or os.cpu_count() or 1
    prog = _Progress(len(points), "serial" if workers == 1 else f"{workers} processes",
                     progress)
    rows: list[dict | None] = [None] * len(points)
    if workers == 1 or len(points) == 1:
        for i, values in enumerate(points):
            rows[i] = evaluate_variant(task, i, values)
            prog.update(rows[i])
        return rows
    ctx = multiprocessing.get_context("spawn")     # no fork of a process with threads
    # the workers leave Ctrl-C to this process (no traceback from each of them), which
    # cancels what has not started and stops them
    pool = cf.ProcessPoolExecutor(max_workers=min(workers, len(points)), mp_context=ctx,
                                  initializer=signal.signal,
                                  initargs=(signal.SIGINT, signal.SIG_IGN))
    try:
        futures = {pool.submit(evaluate_variant, task, i, values): i
                   for i, values in enumerate(points)}
        for fut in cf.as_completed(futures):
            i = futures[fut]
            try:
                rows[i] = fut.result()
            except Exception as exc:                # a worker died: the variant is recorded
                rows[i] = _failed(i, points[i], exc)
            prog.update(rows[i])
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()                        # the variants under way
        raise
    pool.shutdown()
    return rows


def _execute_dask(task: SweepTask, points: list[dict], scheduler, progress: bool):
    from dask.distributed import Client, as_completed
    own = not isinstance(scheduler, Client)
    try:
        client = Client(scheduler, timeout="20s") if own else scheduler
    except (OSError, TimeoutError) as exc:
        raise UsageError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    try:
        workers = len(client.scheduler_info().get("workers", {}))
        prog = _Progress(len(points), f"dask, {workers} workers", progress)
        # The task's key is this sweep's own (hash=False), never its content's hash: a
        # content key is shared with any earlier sweep of the same task on this cluster,
        # whose release (sent asynchronously when it ends) then deletes the data under
        # this one ("Could not find data", every variant "lost dependencies").
        shared = client.scatter(task, broadcast=True, hash=False)
        tag = uuid.uuid4().hex[:8]
        futures = [client.submit(evaluate_variant, shared, i, values, pure=False,
                                 key=f"fpem-sweep-{tag}-{i}")
                   for i, values in enumerate(points)]
        index = {f.key: i for i, f in enumerate(futures)}
        rows: list[dict | None] = [None] * len(points)
        for fut in as_completed(futures):
            i = index[fut.key]
            try:
                rows[i] = fut.result()
            except Exception as exc:                # a worker lost: the variant is recorded
                rows[i] = _failed(i, points[i], exc)
            prog.update(rows[i])
            fut.release()
        return rows
    finally:
        if own:
            client.close()


# --------------------------------------------------------------------------- outputs

def table_columns(design: Design, rows: list[dict]) -> list[str]:
    """Column order: variant, the parameters, the outputs (first seen), status, error."""
    fixed = ["variant", *design.keys]
    tail = ["status", "error"]
    seen = list(OUTPUTS) if any(r["status"] == "ok" and "mean_speed" in r for r in rows) else []
    for r in rows:
        for k in r:
            if k not in fixed and k not in tail and k not in seen and k != "eval_time_s":
                seen.append(k)
    return fixed + seen + tail


def _columns(design: Design, rows: list[dict]) -> dict[str, list]:
    names = table_columns(design, rows)
    cols = {}
    for name in names:
        if name in ("status", "error"):
            cols[name] = [str(r.get(name, "")) for r in rows]
        elif name == "variant":
            cols[name] = [int(r["variant"]) for r in rows]
        else:
            cols[name] = [float(r.get(name, math.nan)) for r in rows]
    return cols


def write_outputs(folder: Path, engine: Engine, design: Design, task: SweepTask,
                  rows: list[dict], executor: str, wall: float) -> list[str]:
    """sweep.parquet, sweep.csv, sweep_<param>.png and sweep.json into ``folder``."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq
    cols = _columns(design, rows)
    table = pa.table(cols)
    meta = {"fpem.sweep": json.dumps({"engine": engine.name, "mode": task.mode})}
    pq.write_table(table.replace_schema_metadata(meta), folder / "sweep.parquet")
    pacsv.write_csv(table, folder / "sweep.csv")
    files = ["sweep.parquet", "sweep.csv"]
    files += _plots(folder, design, cols)
    units = {k: v.unit for k, v in OUTPUTS.items()} if task.mode == "steady" else {}
    failed = [{"variant": r["variant"], "error": r["error"]} for r in rows
              if r["status"] != "ok"]
    times = [r["eval_time_s"] for r in rows if np.isfinite(r.get("eval_time_s", np.nan))]
    info = {
        "engine": engine.name, "engine_source": str(engine.source), "mode": task.mode,
        "speed": task.speed, "scenario": task.scenario, "cycles": task.cycles,
        "design": design.kind, "seed": design.seed, "variants": len(rows),
        "parameters": [{"key": p.key, "start": p.start, "stop": p.stop, "count": p.count}
                       for p in design.params],
        "units": units, "failed": failed, "executor": executor, "wall_time_s": wall,
        "variants_per_second": len(rows) / wall if wall > 0 else None,
        "mean_eval_time_s": float(np.mean(times)) if times else None,
        "files": sorted(files + ["sweep.json"]),
    }
    (folder / "sweep.json").write_text(json_text(info, indent=2), encoding="utf-8")
    return info["files"]


def _tick_text(axis):
    """A tick label function for ``axis``: ``%g`` with at least six digits, more where the
    ticks' spacing is small against their size (150.0135 and 150.0140 read as 150.014
    twice with six), and every integer digit of large values."""
    def text(value, _pos):
        locs = np.asarray(axis.get_majorticklocs(), float)
        digits = 6
        if locs.size > 1:
            step = float(np.min(np.abs(np.diff(locs))))
            big = float(np.max(np.abs(locs)))
            if step > 0 and big > 0:
                digits = max(6, int(math.ceil(math.log10(big / step))) + 2)
            if big >= 1.0:                 # every integer digit: 1556000, not 1.556e+06
                digits = max(digits, int(math.floor(math.log10(big))) + 1)
        return f"{value:.{digits}g}"
    return text


def _plots(folder: Path, design: Design, cols: dict[str, list]) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter
    ok = np.array([s == "ok" for s in cols["status"]])
    outputs = [k for k in cols if k not in ("variant", "status", "error", *design.keys)]
    per_page, ncols = 24, 4
    files = []
    for p in design.keys:
        x = np.asarray(cols[p], float)
        x_unit = key_unit(p)
        for page in range(max(1, math.ceil(len(outputs) / per_page))):
            names = outputs[page * per_page:(page + 1) * per_page]
            nrows = max(1, math.ceil(len(names) / ncols))
            fig, axes = plt.subplots(nrows, ncols, figsize=(4.0 * ncols, 2.9 * nrows),
                                     squeeze=False, constrained_layout=True)
            for ax, name in zip(axes.flat, names):
                y = np.asarray(cols[name], float)
                sel = ok & np.isfinite(y)
                ax.plot(x[sel], y[sel], "o", ms=3.5, color="C0")
                unit = OUTPUTS[name].unit if name in OUTPUTS else ""
                ax.set_title(name + (f" [{unit}]" if unit else ""), fontsize=9)
                ax.set_xlabel(p + (f" [{x_unit}]" if x_unit else ""), fontsize=8)
                ax.tick_params(labelsize=7)
                # full numbers on the ticks: no offset or multiplier text above the axes,
                # where it would run into the title; as many digits as tell the ticks apart
                for axis in (ax.xaxis, ax.yaxis):
                    axis.set_major_formatter(FuncFormatter(_tick_text(axis)))
                ax.grid(alpha=0.3)
            for ax in list(axes.flat)[len(names):]:
                ax.set_visible(False)
            n_fail = int((~ok).sum())
            fig.suptitle(f"sweep over {p}: {int(ok.sum())} variants"
                         + (f" ({n_fail} failed, not shown)" if n_fail else ""), fontsize=10)
            name = f"sweep_{p}.png" if page == 0 else f"sweep_{p}_{page + 1}.png"
            fig.savefig(folder / name, dpi=110)
            plt.close(fig)
            files.append(name)
    return files


def run_sweep(engine: Engine, design: Design, task: SweepTask, out: str | Path, *,
              scheduler=None, workers: int | None = None, progress: bool = True):
    """Evaluate the design and write ``out`` (replaced whole, only when the run got through).

    Returns ``(rows, files)``.  Raises UsageError on bad keys or a folder that is a file.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    check_keys(engine, design)
    executor = ("dask" if scheduler is not None else
                "serial" if (workers or os.cpu_count() or 1) == 1 else "processes")
    wall0 = _time.perf_counter()
    rows = execute(task, design, scheduler=scheduler, workers=workers, progress=progress)
    wall = _time.perf_counter() - wall0
    tmp = make_temp_dir(out.parent, f".{out.name}.", ".tmp")      # the umask's permissions
    try:
        files = write_outputs(tmp, engine, design, task, rows, executor, wall)
        replace_folder(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return rows, files


def run_cli(args) -> int:
    """``fpem sweep``: exit 0 when at least one variant ran, 1 when every one failed."""
    from fpem.definition import load_engine
    from fpem.engine.scenarios.registry import SCENARIOS
    from fpem.outputs import check_writable
    from fpem.sweep.design import design_size, parse_param
    check_writable(args.out)                      # before any work, naming --out
    engine = load_engine(args.engine)
    if not args.param:
        raise UsageError("give at least one --param KEY=START:STOP:N")
    params = [parse_param(p, need_count=args.random is None) for p in args.param]
    if args.random is not None and args.random < 1:
        raise UsageError(f"--random {args.random}: must be at least 1")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be at least 1")
    mode = "steady" if args.steady is not None else "scenario"
    n = design_size(params, args.random)
    workers = args.workers or os.cpu_count() or 1     # a cluster's: not known before it runs
    size = check_size(n, mode, workers, force=args.force)    # before the design is made
    if args.random is not None:
        design = Design.random(params, args.random, args.seed)
    else:
        design = Design.grid(params)
    if args.steady is not None:
        if not (args.steady > 0 and math.isfinite(args.steady)):
            raise UsageError(f"--steady {args.steady}: must be a positive speed in rad/s")
        task = SweepTask(engine.to_dict(), str(engine.source), "steady", speed=args.steady)
    else:
        if args.scenario not in SCENARIOS:
            raise UsageError(f"--scenario {args.scenario!r}: unknown; valid: "
                             f"{', '.join(SCENARIOS)}")
        task = SweepTask(engine.to_dict(), str(engine.source), "scenario",
                         scenario=args.scenario)
    _log(f"sweep: {engine.name}, {design.kind} design over {', '.join(design.keys)}, "
         f"{task.mode} mode: {size}")
    rows, files = run_sweep(engine, design, task, args.out, scheduler=args.scheduler,
                            workers=args.workers)
    n_fail = sum(r["status"] != "ok" for r in rows)
    _log(f"sweep: wrote {args.out}/ ({', '.join(files)}); {len(rows) - n_fail} ok, "
         f"{n_fail} failed")
    return 0 if n_fail < len(rows) else 1
