"""``fpem cranking fit`` on the real 6G75 capture (rusEFI, GPL-3.0, tests/data/crank-captures):
reader, decoder, fit and outputs."""

import json

import pytest

from fpem.cli import main
from shipped_paths import ROOT

DATA = ROOT / "tests" / "data" / "crank-captures"


@pytest.mark.slow
def test_fit_on_the_6g75_capture(tmp_path, capsys):
    out = tmp_path / "fit"
    assert main(["cranking", "fit", str(DATA / "6g75-withsparkplugs-cranking.csv"),
                 "--wheel", "36-2-1-1", "--engine", "mitsubishi_6g75", "--out", str(out)]) == 0
    data = json.loads((out / "fit.json").read_text())
    fig = data["figures"]
    # measured today: mean 172.9 against 166.2 rpm (+4.1 %), ripple 2.08 against 2.22
    # (-6.3 %), six dips each, within 5 deg of the measured ones
    assert abs(fig["mean_rpm"]["relative_error"]) < 0.05
    assert abs(fig["ripple"]["relative_error"]) < 0.10
    assert fig["dips_per_cycle"]["measured"] == fig["dips_per_cycle"]["model"] == 6
    for a, b in zip(fig["dip_angles_deg"]["measured"], fig["dip_angles_deg"]["model"]):
        assert abs(a - b) < 10.0                 # a tooth of the wheel
    assert set(data["parameters"]) >= {"crankshaft.inertia", "starter.stall_torque"}
    assert (out / "fitted.toml").read_text().count("[identification]") == 1
    assert (out / "fit.png").stat().st_size > 20000
    # the fitted engine predicts the plugs out: barely any pressure, faster, no dips
    pred = tmp_path / "out"
    assert main(["cranking", "simulate", "--engine", str(out / "fitted.toml"), "--plugs",
                 "out", "--duration", "3", "--out", str(pred)]) == 0
    s = json.loads((pred / "summary.json").read_text())
    assert s["peak_pressure"] < 1.3e5 and s["ripple"] < 1.05
    assert s["mean_rpm"] > fig["mean_rpm"]["model"]


def test_simulate_command_and_bad_input(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["cranking", "simulate", "--engine", "mitsubishi_6g75", "--duration", "1.5",
                 "--out", str(out)]) == 0
    head = (out / "speed.csv").read_text().splitlines()
    assert head[0] == "time,crank_angle,speed" and len(head) == 1502
    s = json.loads((out / "summary.json").read_text())
    assert {"mean_rpm", "ripple", "dips_per_cycle", "spin_up_s"} <= set(s)
    capsys.readouterr()
    bad = tmp_path / "bad"
    # an engine without [combustion]: no compression ratio, one line, exit 2, nothing written
    assert main(["cranking", "simulate", "--engine", "msl_enginev6", "--out", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fpem: error: ") and err.count("\n") == 1 and not bad.exists()
    assert "compression_ratio" in err
