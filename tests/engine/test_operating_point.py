"""The steady operating point and ``fpem steady`` (fpem.engine.operating_point): JSON keys,
the table, exit codes, and the calibrated thesis_i4 inside the typical ranges."""

import json

import pytest

from fpem.cli import main
from fpem.engine.operating_point import NoOperatingPoint, operating_point
from shipped_paths import ENGINES_DIR

I4 = str(ENGINES_DIR / "thesis_i4.toml")
KEYS = ("throttle_deg", "manifold_pressure", "air_mass_flow", "fuel_mass_flow", "imep_gross",
        "imep_net", "pmep", "fmep", "indicated_efficiency", "peak_pressure",
        "peak_pressure_deg", "speed_min_deg", "speed_max_deg", "speed_fluctuation")


def test_steady_prints_one_json_object(capsys):
    assert main(["steady", "--engine", I4, "--speed", "75"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(KEYS) <= set(out)
    # idle of a 1.3 L four (docs/plausibility.md): manifold pressure, air flow, efficiency,
    # peak pressure, a gas-dominated speed pattern
    assert 28e3 <= out["manifold_pressure"] <= 45e3
    assert 1.5e-3 <= out["air_mass_flow"] <= 3e-3
    assert 0.20 <= out["indicated_efficiency"] <= 0.30
    assert 10e5 <= out["peak_pressure"] <= 20e5
    assert out["speed_min_deg"] < 30.0 and 40.0 <= out["speed_max_deg"] <= 90.0
    # the JSON keeps 12 significant digits (fpem.outputs.JSON_DIGITS): each value is off by
    # at most half a unit of its 12th digit, 5e-12 of itself when it begins with a 1, so the
    # identities hold to the sum of those roundings (a run printed pmep 74486.0369224
    # against imep_gross - imep_net = 74486.036923: 6e-7 apart)
    assert out["fuel_mass_flow"] == pytest.approx(out["air_mass_flow"] / 14.67, rel=1e-11)
    assert out["pmep"] == pytest.approx(out["imep_gross"] - out["imep_net"], abs=5e-12 * (
        out["imep_gross"] + out["imep_net"] + out["pmep"]))


def test_steady_table(capsys):
    assert main(["steady", "--engine", I4, "--speed", "75", "150", "--table"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and "P_man kPa" in lines[0]


@pytest.mark.parametrize("argv", [
    ["--speed", "-5"], ["--speed", "75", "150"], ["--speed", "75", "--spark-advance-deg", "300"],
])
def test_steady_bad_input_exits_2(argv, capsys):
    assert main(["steady", "--engine", I4] + argv) == 2
    assert "fpem: error:" in capsys.readouterr().err


def test_steady_bad_engine_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("schema = 1\n", encoding="utf-8")
    assert main(["steady", "--engine", str(bad), "--speed", "75"]) == 2
    assert "bad.toml" in capsys.readouterr().err


def test_no_steady_state_exits_1(capsys):
    """A load the engine cannot carry at that speed: exit 1 with the reason."""
    assert main(["steady", "--engine", I4, "--speed", "150", "--load", "500"]) == 1
    assert "no steady state" in capsys.readouterr().err


def test_operating_point_spark_option(params):
    a = operating_point(params, 150.0, spark_advance_deg=5.0)
    b = operating_point(params, 150.0)
    assert a.spark_advance_deg == 5.0
    # a late spark needs more air for the same speed and load
    assert a.manifold_pressure > b.manifold_pressure
    with pytest.raises(NoOperatingPoint):
        operating_point(params, 150.0, load_torque=500.0)
