"""Engines in batches: K engine variants, inputs and misfire patterns in one call.

:func:`simulate_batch` runs every member through the crank-angle integrator of
:mod:`fpem.engine.march.integrator` (:func:`simulate_engine`, whose segment sweeps are the compiled
kernel of :mod:`fpem.engine.march.kernels.sweep_kernel` for realization b), one member after
the other on
one core, so each result is exactly the one that member gives alone (the tests compare them
array for array).  The call adds what running many variants needs: one error per member
(raised after the others have run, or returned in its place), progress on stderr, and the
members' parameters built and checked before any member runs.

There is no lockstep path.  Marching the members' numpy sweeps together as rows of
(members, nodes) arrays gained 1.2-1.6x over running them one by one (it removed only the
Python overhead between array passes) and needed the affine force tables that the
conserved charge of issue 9 replaced; the compiled sweeps are faster than that lockstep was
for every member.  What members can share, they share through their parameters: members
with the same :class:`EngineParams` object (members given as the same ``Engine`` object get
one, built once; and the same start angle, spark schedule, A/F) use the
same crank-angle grid and gas-forcing tables, built by the first of them and kept on the
parameters (:func:`fpem.engine.march.integrator._grid`,
:func:`fpem.engine.march.run_tables.tables_for`), with the same numbers bit for
bit.  docs/performance.md gives the measured aggregate, where its time goes, and what a
coarser grid (``step_deg``) gives up in accuracy for speed.
"""

from __future__ import annotations

import sys
import time as _time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from fpem.engine.march.crank_grid import grid_steps, segment_steps
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.integrator import _engine_params, check_settings, simulate_engine
from fpem.engine.march.periodic import START_MODES
from fpem.engine.params import EngineParams

__all__ = ["BatchMember", "simulate_batch"]


@dataclass(frozen=True)
class BatchMember:
    """One member of a batch: an engine (or its parameters), its inputs, its start.

    Attributes
    ----------
    engine : Engine or EngineParams
    inputs : EngineInputs
    x0 : array_like, shape (4,), optional
        ``[P_man, theta, omega, m_ff]``; default the steady state at the initial throttle,
        as :func:`simulate_engine`.
    """

    engine: Any
    inputs: EngineInputs
    x0: Any = None


def simulate_batch(members: Sequence[BatchMember], t_end: float, *, step_deg: float = 2.0,
                   segment_deg: float | None = None, rtol: float = 1e-7, max_sweeps: int = 40,
                   min_speed: float = 2.0, start: str = "mean-value", errors: str = "raise",
                   progress: bool = False, grid_error: bool | None = None,
                   workers: int = 1, march: str | None = None, keep=None) -> list:
    """Simulate every member for ``t_end`` seconds; one :class:`EngineResult` per member.

    Parameters
    ----------
    members : sequence of BatchMember (or ``(engine, inputs[, x0])`` tuples)
    t_end, step_deg, segment_deg, rtol, max_sweeps, min_speed, start, march
        As :func:`fpem.engine.march.integrator.simulate_engine` (the same for every member;
        ``start`` for the members without their own ``x0``).
    errors : {"raise", "return"}
        A member that fails (stall, no convergence, bad input) raises its exception
        (``"raise"``, after the others have run) or is returned as the exception instance
        in its place (``"return"``).
    progress : bool
        Progress lines on stderr (members done, every 2 s of wall time).
    grid_error : bool, optional
        Each member's estimate of its grid error in its ``info["grid_error"]`` (as
        :func:`simulate_engine`: the member run again on half the step).
    workers : int
        Processes to run the members in (default 1: this process).  With more, the
        members are dealt in turn into shares (four per process, so members alike in cost
        spread evenly), each process runs a share as this function does, and the results come
        back in member order: the same numbers as one process gives (a member's run does
        not depend on the others).  The processes are forked where the platform can (they
        start with this process's compiled kernels and tables), else spawned (then the
        members must pickle: a throttle given as a module-level function, not a lambda).
    keep : callable, optional
        ``keep(result)`` is taken in each member's result's place, where the member ran (in
        its worker process with ``workers > 1``): what a batch of many members keeps (a few
        numbers, an array) instead of whole results, about 2 MB each for 6 s of a four
        cylinder on the 2 deg grid.  A member whose ``keep`` raises fails with that
        exception (``errors``).  Spawned processes need it to pickle, as the members.

    Returns
    -------
    list of EngineResult (or of ``keep``'s values; exception instances with
    ``errors="return"``), in member order.
    """
    if errors not in ("raise", "return"):
        raise ValueError(f"errors: 'raise' or 'return', got {errors!r}")
    if start not in START_MODES:
        raise ValueError(f"start: one of {', '.join(START_MODES)}, got {start!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: a whole number of processes, at least 1, got {workers!r}")
    if keep is not None and not callable(keep):
        raise ValueError(f"keep: a function of a member's EngineResult, got {keep!r}")
    members = [m if isinstance(m, BatchMember) else BatchMember(*m) for m in members]
    grid_steps(step_deg)                                 # bad grid: ValueError before any run
    check_settings(rtol, max_sweeps, min_speed)
    if segment_deg is not None:
        segment_steps(segment_deg, step_deg)
    settings = dict(step_deg=step_deg, segment_deg=segment_deg, rtol=rtol,
                    max_sweeps=max_sweeps, min_speed=min_speed, grid_error=grid_error,
                    march=march)
    if workers > 1 and len(members) > 1:
        out = _in_processes(members, t_end, dict(settings, start=start, progress=progress),
                            min(workers, len(members)), keep)
        return _raise_first(out) if errors == "raise" else out
    # id(Engine) -> its EngineParams: members given the same Engine share one (and the
    # tables kept on it); ``members`` keeps the engines alive, so their ids stay unique
    built: dict = {}
    out: list = []
    last = wall0 = _time.perf_counter()
    for k, m in enumerate(members):
        try:
            if isinstance(m.engine, EngineParams):
                params = m.engine
            else:
                params = built.get(id(m.engine))
                if params is None:
                    params = built[id(m.engine)] = _engine_params(m.engine, None)
            # simulate_engine checks the member's inputs and start (a bad member: its own
            # error, in its place)
            own = m.x0 is not None
            res = simulate_engine(params, m.inputs, t_end, x0=m.x0,
                                  start="mean-value" if own else start, **settings)
            out.append(res if keep is None else keep(res))
        except Exception as exc:
            out.append(exc)
        if progress and _time.perf_counter() - last > 2.0:
            last = _time.perf_counter()
            print(f"  simulate_batch: {k + 1} / {len(members)} members, "
                  f"{last - wall0:.1f} s", file=sys.stderr, flush=True)
    return _raise_first(out) if errors == "raise" else out


def _raise_first(out: list) -> list:
    """``out``, or the first member's exception in it raised, with a note naming the
    member (its index in ``members``: in a batch of hundreds the error alone does not say
    which one failed)."""
    for k, res in enumerate(out):
        if isinstance(res, BaseException):
            res.add_note(f"(member {k} of the {len(out)} of simulate_batch, the first that "
                         "failed; errors='return' gives each member's result or exception "
                         "in its place)")
            raise res
    return out


#: Shares per worker process of :func:`_in_processes` (more: better balance at the end, one
#: more shared-memory block each).
_SHARES_PER_WORKER = 4
#: The members of :func:`_in_processes` and the batch's ``keep``, set in each worker
#: process by its initializer (forked processes get them without pickling: a member's
#: throttle, or ``keep``, may be any callable).
_MEMBERS: list = []
_KEEP = None


def _set_members(members, keep=None) -> None:
    global _MEMBERS, _KEEP
    _MEMBERS, _KEEP = members, keep


def _share(index, t_end, settings):
    """One process's share of :func:`_in_processes`: the members at ``index``, their
    results (or ``keep``'s values) or errors, packed by :func:`_pack`."""
    return _pack(simulate_batch([_MEMBERS[k] for k in index], t_end, errors="return",
                                keep=_KEEP, **settings))


def _pack(obj):
    """``obj`` pickled with its arrays' memory out of band, in one shared-memory block:
    ``(pickle bytes, block name or None, buffer sizes or None)``.  A result's arrays are
    megabytes; through the pool's pipe they cost more than the run (6 ms a result against
    2.5 ms of march on the users' batch, measured), through shared memory one copy.  When
    the shared memory has no room (a small ``/dev/shm``), in band through the pipe."""
    import pickle
    buffers = []
    data = pickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    sizes = [r.nbytes for r in raws]
    if not sum(sizes):
        return data, None, sizes
    name = _write_block(raws)
    if name is None:
        return pickle.dumps(obj, protocol=5), None, None
    return data, name, sizes


def _write_block(raws):
    """A new shared-memory block holding ``raws`` one after the other: its name, or None
    when there is no room.  On POSIX the buffers are written with ``pwritev`` (the kernel
    copies them into the block's pages: half the time of a copy through a mapping, which
    faults every page in twice; a full ``/dev/shm`` is an ``OSError`` here, not a SIGBUS
    on a page later) and the parent takes the block over (:func:`_unpack`); elsewhere
    None."""
    import os
    try:
        import secrets
        import _posixshmem
    except ImportError:
        _posixshmem = None
    if _posixshmem is None or not hasattr(os, "pwritev"):   # Windows: in band
        return None
    name = "/fpem_" + secrets.token_hex(8)
    fd = _posixshmem.shm_open(name, os.O_CREAT | os.O_EXCL | os.O_RDWR, mode=0o600)
    try:
        try:
            _write_all(fd, raws)
        except OSError:
            _posixshmem.shm_unlink(name)
            return None
    finally:
        os.close(fd)
    return name


def _write_all(fd: int, raws) -> None:
    """``raws`` written to ``fd`` from offset 0, one after the other (``pwritev`` in
    groups of at most ``IOV_MAX`` buffers, a short write resumed where it stopped)."""
    import os
    group = max(1, min(os.sysconf("SC_IOV_MAX"), 1024))     # POSIX: pwritev has sysconf
    pos, pending = 0, [memoryview(r).cast("B") for r in raws if r.nbytes]
    while pending:
        chunk = pending[:group]
        done = os.pwritev(fd, chunk, pos)
        if done <= 0:
            raise OSError("pwritev wrote nothing")
        pos += done
        for k, buf in enumerate(chunk):        # drop what was written, keep the rest
            if done < buf.nbytes:
                pending = [buf[done:]] + pending[k + 1:]
                break
            done -= buf.nbytes
        else:
            pending = pending[len(chunk):]


def _free_block(name: str) -> None:
    """Unlink a block of :func:`_write_block` (nothing when it is gone already)."""
    import _posixshmem
    try:
        _posixshmem.shm_unlink(name)
    except FileNotFoundError:
        pass


def _discard(futures) -> None:
    """Free the blocks of the shares that finished, when the batch is given up (an
    interrupt, a failed process): shared memory outlives the processes otherwise."""
    for f in futures:
        f.cancel()
        if f.done() and not f.cancelled() and f.exception() is None and f.result()[1]:
            _free_block(f.result()[1])


def _unpack(packed):
    """The object of :func:`_pack`, the block's name freed at once: the arrays keep its
    pages mapped (no copy) for as long as they live."""
    import pickle
    data, name, sizes = packed
    if sizes is None:
        return pickle.loads(data)                       # in band (no shared memory)
    if name is None:
        return pickle.loads(data, buffers=[bytearray(0) for _ in sizes])
    import mmap
    import os
    import _posixshmem
    fd = _posixshmem.shm_open(name, os.O_RDWR, mode=0o600)
    try:
        mapped = memoryview(mmap.mmap(fd, sum(sizes)))
    finally:
        os.close(fd)
        _posixshmem.shm_unlink(name)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    return pickle.loads(data, buffers=[mapped[a:b] for a, b in zip(offsets[:-1],
                                                                     offsets[1:])])


def _in_processes(members, t_end, settings, workers: int, keep=None) -> list:
    """:func:`simulate_batch` of ``members`` in ``workers`` processes (member ``k`` in share
    ``k % n`` of ``n`` shares); the results in member order."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    # four shares per process, dealt in turn: the parent takes in one share's results
    # while the processes run the next, and a process that ends early takes another
    n = min(len(members), _SHARES_PER_WORKER * workers)
    index = [list(range(w, len(members), n)) for w in range(n)]
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_set_members,
                             initargs=(list(members), keep)) as pool:
        done = [pool.submit(_share, idx, t_end, settings) for idx in index]
        try:
            results = [_unpack(f.result()) for f in done]
        except BaseException:
            _discard(done)
            raise
    out: list = [None] * len(members)
    for idx, res in zip(index, results):
        for k, r in zip(idx, res):
            out[k] = r
    return out
