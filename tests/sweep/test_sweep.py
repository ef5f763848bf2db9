"""fpem.sweep: designs, one table whichever executor runs it, failures kept, the CLI."""

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

import fpem
from fpem.cli import main
from fpem.errors import UsageError
from fpem.sweep.design import Design, ParamRange, apply_variant, check_keys, parse_param
from fpem.sweep.outputs import OUTPUTS, SweepTask, evaluate_variant
from fpem.sweep.runner import execute, run_sweep

from shipped_paths import ENGINES_DIR

I4 = str(ENGINES_DIR / "thesis_i4.toml")


def test_parse_param_and_errors():
    assert parse_param("rod.length=0.13:0.16:4") == ParamRange("rod.length", 0.13, 0.16, 4)
    assert parse_param("crankshaft.inertia=0.1:0.2", need_count=False).count is None
    for bad in ("rod.length=0.13:0.16", "length=1:2:3", "rod.length=a:2:3",
                "rod.length=1:2:0", "rod.length=1:inf:2", "rod.length"):
        with pytest.raises(UsageError, match="--param"):
            parse_param(bad)


def test_grid_is_the_product_first_key_slowest_and_random_is_seeded():
    d = Design.grid([ParamRange("rod.length", 0.13, 0.16, 2),
                     ParamRange("crankshaft.inertia", 0.1, 0.3, 3)])
    assert len(d) == 6
    assert [p["rod.length"] for p in d.points] == [0.13] * 3 + [0.16] * 3
    assert [p["crankshaft.inertia"] for p in d.points[:3]] == np.linspace(0.1, 0.3, 3).tolist()
    r1 = Design.random([ParamRange("rod.length", 0.13, 0.16)], 5, seed=3)
    r2 = Design.random([ParamRange("rod.length", 0.13, 0.16)], 5, seed=3)
    assert r1.points == r2.points and r1.points != Design.random(r1.params, 5, 4).points
    assert all(0.13 <= p["rod.length"] <= 0.16 for p in r1.points)
    with pytest.raises(UsageError, match="more than once"):
        Design.grid([ParamRange("rod.length", 1, 2, 2)] * 2)


def test_apply_variant_sets_defaults_and_every_cylinder(i4):
    e = apply_variant(i4.to_dict(), {"rod.length": 0.16, "crankshaft.inertia": 0.2,
                                     "combustion.compression_ratio": 9.0})
    assert all(c.rod.length == 0.16 for c in e.cylinders)
    assert e.crankshaft.inertia == 0.2
    assert e.section("combustion")["compression_ratio"] == 9.0
    with pytest.raises(UsageError, match="rod.lenght"):
        check_keys(i4, Design.grid([ParamRange("rod.lenght", 0.1, 0.2, 2)]))
    check_keys(i4, Design.grid([ParamRange("rod.length", 0.1, 0.2, 2)]))


def test_a_swept_rod_length_derives_what_the_file_does_not_give(i4):
    """flat_twin gives no rod CoM: sweeping rod.length puts it at the new middle; the
    I4 gives its rod inertia, which stays.  (The sweep's tasks carry engine.to_dict().)"""
    twin = fpem.load_engine(ENGINES_DIR / "flat_twin.toml")
    assert twin.cylinders[0].rod.derived == {"com_from_big_end"}
    e = apply_variant(twin.to_dict(), {"rod.length": 0.14})
    assert [c.rod.com_from_big_end for c in e.cylinders] == [0.07, 0.07]
    assert [c.rod.inertia for c in e.cylinders] == [c.rod.inertia for c in twin.cylinders]
    longer = apply_variant(i4.to_dict(), {"rod.length": 0.16})
    assert all(c.rod.inertia == i4.cylinders[0].rod.inertia for c in longer.cylinders)


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "eval_time_s"} for r in rows]


def _design_and_task(i4):
    task = SweepTask(i4.to_dict(), I4, "steady", speed=150.0, cycles=2)
    return task, Design.grid([ParamRange("rod.length", 0.04, 0.16, 3)])    # 0.04 < radius


@pytest.mark.slow
def test_same_table_in_local_processes(i4):
    task, design = _design_and_task(i4)
    assert _strip(execute(task, design, workers=2, progress=False)) \
        == _strip(execute(task, design, workers=1, progress=False))


def test_same_table_serial_and_local_cluster(i4):
    """A 2-worker LocalCluster gives the serial table exactly (by Client and by address);
    the failed variant (a rod that cannot reach) is recorded with its error.

    Each sweep scatters the task under a key of its own.  Under the task's content hash (dask's
    default) the by-address sweep shared the first one's key, and the first one's release,
    which reaches the scheduler asynchronously, now and then deleted the data under the second:
    every variant "lost dependencies" (seen once in CI)."""
    from dask.distributed import Client, LocalCluster

    class Recording(Client):
        keys: list = []

        def scatter(self, *args, **kwargs):
            out = super().scatter(*args, **kwargs)
            self.keys.append(out.key)
            return out

    task, design = _design_and_task(i4)
    serial = _strip(execute(task, design, workers=1, progress=False))
    assert [r["status"] for r in serial] == ["failed", "ok", "ok"]
    assert "rod" in serial[0]["error"] and "EngineDefinitionError" in serial[0]["error"]
    assert set(OUTPUTS) <= set(serial[1]) and all(math.isfinite(serial[1][k]) for k in OUTPUTS)
    assert serial[1]["rod_tension_max"] != serial[2]["rod_tension_max"]
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None,
                      processes=True) as cluster, Recording(cluster) as client:
        on_cluster = _strip(execute(task, design, scheduler=client, progress=False))
        again = _strip(execute(task, design, scheduler=client, progress=False))
        by_address = _strip(execute(task, design, scheduler=cluster.scheduler_address,
                                    progress=False))
    assert on_cluster == serial and again == serial and by_address == serial
    assert len(client.keys) == 2 and client.keys[0] != client.keys[1]


def test_evaluate_variant_never_raises(i4):
    task = SweepTask(i4.to_dict(), I4, "steady", speed=-5.0, cycles=2)
    row = evaluate_variant(task, 7, {"rod.length": 0.145})
    assert row["status"] == "failed" and row["variant"] == 7 and row["error"]


def test_cli_writes_parquet_csv_plots(tmp_path, capsys):
    out = tmp_path / "sw"
    code = main(["sweep", "--engine", I4, "--param", "rod.length=0.14:0.15:2",
                 "--steady", "150", "--workers", "1", "--out", str(out)])
    assert code == 0
    err = capsys.readouterr().err
    assert "2/2 variants done" in err
    table = pq.read_table(out / "sweep.parquet").to_pydict()
    assert table["rod.length"] == [0.14, 0.15] and table["status"] == ["ok", "ok"]
    csv_head = (out / "sweep.csv").read_text().splitlines()[0]
    assert csv_head.startswith('"variant","rod.length","throttle_deg"')
    info = json.loads((out / "sweep.json").read_text())
    assert info["variants"] == 2 and info["units"]["rod_tension_max"] == "N"
    assert (out / "sweep_rod.length.png").stat().st_size > 10_000
    assert np.allclose(table["mean_speed"], 150.0, rtol=0.05)


@pytest.mark.parametrize("argv,message", [
    (["--param", "rod.nope=1:2:2", "--steady", "150"], "rod.nope"),
    (["--param", "rod.length=1:2", "--steady", "150"], "KEY=START:STOP:N"),
    (["--param", "rod.length=0.1:0.2:2", "--scenario", "no-such"], "unknown"),
    (["--param", "rod.length=0.1:0.2:2", "--steady", "-1"], "positive"),
])
def test_cli_bad_input_exits_2(tmp_path, capsys, argv, message):
    code = main(["sweep", "--engine", I4, *argv, "--out", str(tmp_path / "x")])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_sweep_row_is_its_variant_run_directly(i4):
    """An independent recomputation of a row: the variant built by Engine.with_changes (not
    the sweep's dict path), run directly for 40 cycles at the row's throttle.  The row's
    speed is the requested one (the steady mode corrects the throttle on the full model),
    and every output agrees with the direct run within what the two windows' settling
    allows: a worker that evaluated 1.05x (or a wrong variant) fails every line."""
    from fpem.engine import EngineInputs, EngineParams, simulate_engine
    from fpem.mechanism.phasing import FOUR_PI
    task = SweepTask(i4.to_dict(), I4, "steady", speed=150.0, cycles=4)
    row = evaluate_variant(task, 0, {"rod.length": 0.15})
    assert row["status"] == "ok", row["error"]
    # the settling runs leave e^-5 of a throttle correction: 0.02 rad/s measured
    assert abs(row["speed_error"]) < 0.05 and abs(row["mean_speed"] - 150.0) < 0.05
    params = EngineParams.from_engine(i4.with_changes(rod={"length": 0.15}), "b")
    r = simulate_engine(params, EngineInputs(throttle=row["throttle_deg"]), 40 * FOUR_PI / 150)
    t0 = r.time[-1] - 4 * FOUR_PI / 150
    w = r.time >= t0
    # the direct run has settled (40 cycles, 3.4 s, five slow time constants): its mean
    # speed is the row's within the row's own settling error
    assert abs(r.mean_speed(t0) - row["mean_speed"]) < 0.05
    p_mean = np.trapezoid(r.manifold_pressure[w], r.time[w]) / (r.time[-1] - t0)
    # cycle means at the same throttle and speed: 1e-3 is 30x the measured 4 Pa / 32 kPa
    assert row["manifold_pressure"] == pytest.approx(p_mean, rel=1e-3)
    assert row["imep"] == pytest.approx(np.mean(r.cycle_imep[-8:]), rel=1e-3)
    # the largest pressure of four cycles moves 0.3 % with the cycle-to-cycle charge
    assert row["peak_pressure"] == pytest.approx(r.cylinder_pressure[w].max(), rel=1e-2)
    assert row["speed_fluctuation"] == pytest.approx(np.ptp(r.speed[w]), rel=2e-2)


def test_the_plots_say_the_parameter_unit_and_tell_the_ticks_apart():
    """A user's look at `sweep_rod.length.png`: the x axis had no unit, and the mean-speed
    ticks read 150.014, 150.014, 150.013, 150.013 (six digits for 150.0135..150.0150)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from fpem.schema import key_unit
    from fpem.sweep.runner import _tick_text
    assert (key_unit("rod.length"), key_unit("crankshaft.inertia"),
            key_unit("intake.gas_constant"), key_unit("friction.a2")) == \
        ("m", "kg m^2", "J/(kg K)", "Pa (s/rad)^2")
    assert key_unit("intake.discharge_coefficient") == key_unit("no.such") == ""
    fig, ax = plt.subplots()
    ax.plot([0, 1, 2, 3], [150.0125, 150.0138, 150.0144, 150.0157])
    ax.set_ylim(150.0125, 150.0157)
    fig.canvas.draw()
    text = _tick_text(ax.yaxis)
    labels = [text(v, i) for i, v in enumerate(ax.yaxis.get_majorticklocs())]
    assert len(set(labels)) == len(labels)
    ax.set_ylim(1549000.0, 1556000.0)
    fig.canvas.draw()
    assert all("e+" not in text(v, i) for i, v in enumerate(ax.yaxis.get_majorticklocs()))
    plt.close(fig)
