"""fpem.engine.march.batch: a batch equals its members simulated alone, exactly."""

import numpy as np
import pytest

from fpem.engine.march import cycle_forcing
from fpem.engine.march.batch import BatchMember, simulate_batch
from fpem.engine.commands.inputs import EngineInputs, EngineStallError, MisfirePattern
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams
from fpem.engine.operating.steady import steady_state, throttle_for_speed

FIELDS = ("time", "crank_angle", "speed", "manifold_pressure", "fuel_film",
          "cylinder_pressure", "piston_force", "crank_torque", "cycle_imep", "fired",
          "delivered_air_fuel_ratio")


@pytest.fixture(scope="module")
def members(request):
    import fpem
    from shipped_paths import ENGINES_DIR
    i4 = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    out = []
    misfires = [MisfirePattern(), MisfirePattern(), MisfirePattern.persistent_in(2),
                MisfirePattern.single(1, 2), MisfirePattern()]
    for k, mis in enumerate(misfires):
        e = i4.with_changes(crankshaft={"inertia": 0.08 + 0.01 * k},
                            rod={"length": 0.14 + 0.003 * k})
        p = EngineParams.from_engine(e)
        thr = throttle_for_speed(p, EngineInputs(throttle=0.0), 120.0 + 10 * k)
        inputs = EngineInputs(throttle=thr, misfire=mis,
                              spark_advance_deg=None if k != 4 else 20.0)
        out.append(BatchMember(p, inputs, steady_state(p, inputs).state(0.2 * k)))
    # a member with a time-varying throttle and one given as an Engine with default x0
    out.append(BatchMember(out[0].engine, EngineInputs(
        throttle=lambda t: out[0].inputs.throttle + 2.0 * np.minimum(t, 0.5))))
    out.append(BatchMember(i4, EngineInputs(throttle=out[1].inputs.throttle)))
    return out


def test_batch_equals_members_alone(members):
    t_end = 0.8
    batch = simulate_batch(members, t_end)
    for m, got in zip(members, batch):
        alone = simulate_engine(m.engine, m.inputs, t_end, x0=m.x0)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(got, name), getattr(alone, name),
                                          err_msg=name)
        assert got.info["sweeps"] == alone.info["sweeps"]
        assert got.info["segments"] == alone.info["segments"]
        # every member runs the compiled step march, as alone (fpem/engine/march/batch.py),
        # the member with a callable throttle too (fpem/engine/march/kernels/input_calls.py)
        assert got.info["sweeps_compiled"] and got.info["march"] == "step"
    assert np.ptp([r.mean_speed() for r in batch]) > 5.0        # the members do differ


def test_failed_member_is_returned_or_raised(members):
    m = members[0]
    stall = BatchMember(m.engine, EngineInputs(throttle=m.inputs.throttle, load_torque=400.0),
                        m.x0)
    bad = BatchMember(m.engine, EngineInputs(throttle=500.0), m.x0)   # out of range
    out = simulate_batch([stall, m, bad], 0.5, errors="return")
    assert isinstance(out[0], EngineStallError)
    assert isinstance(out[2], ValueError) and "throttle" in str(out[2])
    alone = simulate_engine(m.engine, m.inputs, 0.5, x0=m.x0)
    np.testing.assert_array_equal(out[1].speed, alone.speed)
    with pytest.raises(EngineStallError) as info:
        simulate_batch([m, stall, bad], 0.5)
    # the error names its member (in a batch of hundreds it alone does not say which)
    assert info.value.__notes__[-1].startswith("(member 1 of the 3 of simulate_batch")


def test_other_realizations_run_alone(members):
    m = members[0]
    mvem = BatchMember(m.engine.with_realization("mvem"), m.inputs, m.x0)
    got = simulate_batch([mvem, m], 0.3)
    alone = simulate_engine(mvem.engine, m.inputs, 0.3, x0=m.x0)
    np.testing.assert_array_equal(got[0].speed, alone.speed)
    # the MVEM runs compiled too, on the step march (fpem/engine/march/mean_step.py)
    assert got[0].info["march"] == "step" and got[0].info["sweeps_compiled"]
    assert got[1].info["sweeps_compiled"]


def test_members_sharing_parameters_equal_fresh_runs(members):
    """Members with one EngineParams share its grid and gas tables (kept on the
    parameters, fpem/engine/march/cycle_forcing.py); each result is still exactly the one a
    fresh copy of the parameters gives: healthy, misfiring, a constant spark, another
    start angle and an overrun with the fuel cut-off, in an order that reuses the tables."""
    p = EngineParams.from_engine(members[-1].engine)          # the shipped thesis_i4
    thr = throttle_for_speed(p, EngineInputs(throttle=0.0), 150.0)
    high = throttle_for_speed(p, EngineInputs(throttle=0.0), 250.0)
    cases = [EngineInputs(throttle=thr), EngineInputs(throttle=thr, misfire=MisfirePattern
                                                      .persistent_in(3)),
             EngineInputs(throttle=thr, spark_advance_deg=18.0), EngineInputs(throttle=thr)]
    starts = [0.0, 0.0, 0.0, 1.0]
    shared = [BatchMember(p, inp, steady_state(p, inp).state(th))
              for inp, th in zip(cases, starts)]
    idle = throttle_for_speed(p, EngineInputs(throttle=0.0), 75.0)
    shared.append(BatchMember(p, EngineInputs(throttle=idle),
                              steady_state(p, EngineInputs(throttle=high)).state(0.0)))
    got = simulate_batch(shared + shared[:1], 0.5)
    assert got[-1].cycles["fuel_cut"].sum() == 0 and got[4].cycles["fuel_cut"].any()
    for m, res in zip(shared + shared[:1], got):
        fresh = EngineParams.from_engine(p.engine)
        cycle_forcing.clear_run_tables()          # built afresh, not found in the process
        alone = simulate_engine(fresh, m.inputs, 0.5, x0=m.x0)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(res, name), getattr(alone, name),
                                          err_msg=name)
        for key, value in alone.cycles.items():
            np.testing.assert_array_equal(res.cycles[key], value, err_msg=key)


def test_workers_give_the_same_results(members):
    """Two worker processes: every member's result array for array the one of one process
    (a member's run does not depend on the others), errors in their members' places, the
    order kept (members alike in cost are dealt to the processes in turn)."""
    m = members[0]
    stall = BatchMember(m.engine, EngineInputs(throttle=m.inputs.throttle, load_torque=400.0),
                        m.x0)
    batch = list(members) + [stall]
    one = simulate_batch(batch, 0.4, errors="return")
    two = simulate_batch(batch, 0.4, errors="return", workers=2)
    assert len(two) == len(batch)
    for a, b in zip(one[:-1], two[:-1]):
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    assert isinstance(two[-1], EngineStallError) and two[-1].time == one[-1].time
    with pytest.raises(EngineStallError) as info:
        simulate_batch(batch, 0.4, workers=2)
    assert info.value.__notes__[-1].startswith(f"(member {len(batch) - 1} of the {len(batch)} ")
    with pytest.raises(ValueError, match="workers"):
        simulate_batch(batch, 0.4, workers=0)


def test_keep_takes_each_results_place_where_the_member_ran(members):
    """``keep`` reduces each member's result where it ran (in its worker with workers=2, a
    lambda through the fork): the values ``keep`` gives the full results, a member whose
    ``keep`` raises fails with that error in its place, and a ``keep`` that is no function
    is refused before any run."""
    batch = list(members[:4])
    full = simulate_batch(batch, 0.3)

    def keep(res):
        return res.mean_speed(), res.speed[-3:].copy(), res.info["segments"]

    for workers in (1, 2):
        got = simulate_batch(batch, 0.3, keep=keep, workers=workers)
        assert len(got) == len(batch)
        for g, res in zip(got, full):
            w = keep(res)
            assert g[0] == w[0] and g[2] == w[2]
            np.testing.assert_array_equal(g[1], w[1])
        picky = simulate_batch(batch, 0.3, keep=lambda r: 1.0 / (r.mean_speed() > 125.0),
                               errors="return", workers=workers)
        for g, res in zip(picky, full):
            if res.mean_speed() > 125.0:
                assert g == 1.0
            else:
                assert isinstance(g, ZeroDivisionError)
    assert any(r.mean_speed() > 125.0 for r in full) and any(r.mean_speed() <= 125.0
                                                              for r in full)
    with pytest.raises(ValueError, match="keep"):
        simulate_batch(batch, 0.3, keep="mean_speed")


def _blocks():
    import os
    return {n for n in os.listdir("/dev/shm") if n.startswith("fpem_")} \
        if os.path.isdir("/dev/shm") else set()


def test_workers_results_through_shared_memory_or_the_pipe(members, monkeypatch):
    """The workers' results come back through shared memory, and through the pipe when it
    has no room (the worker's block refused): the same arrays either way, and no block
    left behind in /dev/shm."""
    from fpem.engine.march import batch
    before = _blocks()
    batch_members = list(members[:4])
    one = simulate_batch(batch_members, 0.3)
    shm = simulate_batch(batch_members, 0.3, workers=2)
    monkeypatch.setattr(batch, "_write_block", lambda raws: None)   # forked: inherited
    pipe = simulate_batch(batch_members, 0.3, workers=2)
    for a, b, c in zip(one, shm, pipe):
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
            np.testing.assert_array_equal(getattr(c, name), getattr(a, name), err_msg=name)
    assert _blocks() == before


def test_a_block_is_written_whole_through_short_writes_and_refused_when_full(monkeypatch):
    """``_write_block`` resumes a short ``pwritev`` where it stopped (the block holds every
    byte, in order), and a full ``/dev/shm`` (ENOSPC part-way) gives None with the block
    unlinked, so the result goes through the pipe."""
    import errno
    import os
    from fpem.engine.march import batch
    if not hasattr(os, "pwritev") or not os.path.isdir("/dev/shm"):
        pytest.skip("POSIX shared memory only")          # Windows: always in band
    rng = np.random.default_rng(5)
    arrays = [rng.random(n) for n in (3, 0, 1000, 17, 4096)]
    raws = [memoryview(a).cast("B") for a in arrays]
    size = sum(r.nbytes for r in raws)
    real = os.pwritev
    calls = []

    def short(fd, buffers, offset):                   # at most 1000 bytes a call
        calls.append(offset)
        head, left = [], 1000
        for b in buffers:
            head.append(b[:left])
            left -= head[-1].nbytes
            if not left:
                break
        return real(fd, head, offset)

    before = _blocks()
    monkeypatch.setattr(os, "pwritev", short)
    name = batch._write_block(raws)
    assert name is not None and len(calls) == -(-size // 1000)
    data, sizes = b"", [r.nbytes for r in raws]
    with open("/dev/shm" + name, "rb") as f:
        data = f.read()
    batch._free_block(name)
    assert data == b"".join(bytes(r) for r in raws) and len(data) == sum(sizes)

    def full(fd, buffers, offset):
        if offset:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, buffers[:1], offset)

    monkeypatch.setattr(os, "pwritev", full)
    assert batch._write_block(raws) is None
    assert _blocks() == before
