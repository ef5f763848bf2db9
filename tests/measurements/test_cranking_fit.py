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
    # the targets (mean within 3 %, ripple within 10 %, spin-up within 20 %); measured
    # today: mean 167.8 against 166.2 rpm (+1.0 %), ripple 2.232 against 2.218 (+0.6 %),
    # spin-up 0.572 against 0.498 s (+14.8 %), six dips each, within 5 deg of the measured
    assert abs(fig["mean_rpm"]["relative_error"]) < 0.03
    assert abs(fig["ripple"]["relative_error"]) < 0.10
    assert abs(fig["spin_up_s"]["relative_error"]) < 0.20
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


@pytest.mark.slow
def test_kawasaki_fit_with_the_plug_and_prediction_without(tmp_path, capsys):
    """Fit with the plug in, predict with it out, compare with the capture without it."""
    out = tmp_path / "fit"
    assert main(["cranking", "fit", str(DATA / "kawasaki-8-1-with-spark-plug-re_11.teeth"),
                 "--wheel", "8-1", "--engine", str(DATA / "kawasaki-estimate.toml"),
                 "--out", str(out)]) == 0
    fig = json.loads((out / "fit.json").read_text())["figures"]
    # measured today: +1.2 %, -2.9 %, 4 dips each, +2.4 %
    assert abs(fig["mean_rpm"]["relative_error"]) < 0.03
    assert abs(fig["ripple"]["relative_error"]) < 0.10
    assert fig["dips_per_cycle"]["model"] == 4
    assert abs(fig["spin_up_s"]["relative_error"]) < 0.20
    pred = tmp_path / "out"
    assert main(["cranking", "simulate", "--engine", str(out / "fitted.toml"), "--plugs", "out",
                 "--compare", str(DATA / "kawasaki-8-1-without-spark-plug-re_18.teeth"),
                 "--wheel", "8-1", "--out", str(pred)]) == 0
    comp = json.loads((pred / "compare.json").read_text())
    # the prediction: 295.7 against 317.4 rpm measured (-6.8 %: the model has the engine
    # slower without its plug, the capture 2.5 % faster; docs/cranking.md), ripple 1.004
    # against 1.049.  A regression guard at the measured miss, not a target met.
    assert comp["relative_error"]["mean_rpm"] == pytest.approx(-0.068, abs=0.02)
    assert comp["model"]["ripple"] < 1.02 and comp["measured"]["ripple"] < 1.06
