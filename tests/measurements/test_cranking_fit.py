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
    assert data["fit"] == {"adequate": True, "why": []}
    assert "not adequate" not in capsys.readouterr().err
    assert (out / "fitted.toml").read_text().count("[identification]") == 1
    assert (out / "fit.png").stat().st_size > 20000
    # the fitted engine predicts the plugs out: barely any pressure, faster, no dips
    pred = tmp_path / "out"
    assert main(["cranking", "simulate", "--engine", str(out / "fitted.toml"), "--plugs",
                 "out", "--duration", "3", "--out", str(pred)]) == 0
    s = json.loads((pred / "summary.json").read_text())
    assert s["peak_pressure"] < 1.3e5 and s["ripple"] < 1.05
    assert s["mean_rpm"] > fig["mean_rpm"]["model"]
    # against the engine's own capture with its plugs out (rusEFI's, recorded apart from
    # the other): 188.9 rpm predicted against 163.0 measured (+15.9 %, 25 Dec: the model
    # has it 12.5 % faster than with the plugs, the captures 2 % slower; docs/cranking.md),
    # ripple 1.005 against 1.029, spin-up 0.33 against 0.54 s.  A regression guard at the
    # measured miss, not a target met.
    cmp_dir = tmp_path / "compare"
    assert main(["cranking", "simulate", "--engine", str(out / "fitted.toml"), "--plugs",
                 "out", "--compare", str(DATA / "6g75-without-spark-crank.csv"), "--wheel",
                 "36-2-1-1", "--out", str(cmp_dir)]) == 0
    comp = json.loads((cmp_dir / "compare.json").read_text())
    assert comp["relative_error"]["mean_rpm"] == pytest.approx(0.156, abs=0.02)
    assert comp["model"]["ripple"] < 1.02 and comp["measured"]["ripple"] < 1.05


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
    assert json.loads((out / "fit.json").read_text())["fit"]["adequate"] is True
    assert abs(fig["spin_up_s"]["relative_error"]) < 0.20
    pred = tmp_path / "out"
    assert main(["cranking", "simulate", "--engine", str(out / "fitted.toml"), "--plugs", "out",
                 "--compare", str(DATA / "kawasaki-8-1-without-spark-plug-re_18.teeth"),
                 "--wheel", "8-1", "--out", str(pred)]) == 0
    comp = json.loads((pred / "compare.json").read_text())
    # the prediction: 301.0 against 317.4 rpm measured (-5.2 %, 25 Dec; -6.8 % when the
    # guard was set, with the same code and older libraries: docs/cranking.md): the model
    # has the engine slower without its plug, the capture 2.5 % faster; ripple 1.004
    # against 1.049.  A regression guard at the measured miss, not a target met.
    assert comp["relative_error"]["mean_rpm"] == pytest.approx(-0.068, abs=0.02)
    assert comp["model"]["ripple"] < 1.02 and comp["measured"]["ripple"] < 1.06


@pytest.mark.slow
def test_a_wrong_wheel_is_a_fit_that_explains_nothing(tmp_path, capsys):
    """The 6G75's capture decoded as a 60-2 wheel: the fit runs (exit 0, as identify) but is
    not adequate, on stderr and in fit.json: values not determined (inertia 0.54 +- 1.8),
    12 dips against the model's 6, ripple 5.7 against 1.0 % (found by a user's mistake:
    it used to end as a confident fit)."""
    out = tmp_path / "fit"
    assert main(["cranking", "fit", str(DATA / "6g75-withsparkplugs-cranking.csv"),
                 "--wheel", "60-2", "--engine", "mitsubishi_6g75", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "the fit is not adequate" in err and "--wheel" in err
    verdict = json.loads((out / "fit.json").read_text())["fit"]
    assert verdict["adequate"] is False
    assert any("crankshaft.inertia" in w and "not determined" in w for w in verdict["why"])
    assert any("12 compression dips" in w for w in verdict["why"])
    assert any("does not look like its --wheel" in w and "every 32 teeth" in w
               for w in verdict["why"])


def _fit_data(**over):
    """A fit.json's parts that :func:`adequacy` reads, of a good fit (the 6G75's)."""
    data = {"plugs": "in", "cylinders": 6,
            "parameters": {"crankshaft.inertia": {"value": 0.076, "sigma": 0.0046},
                           "cranking.wheel_tdc_deg": {"value": 88.9, "sigma": 0.46}},
            "figures": {"dips_per_cycle": {"measured": 6, "model": 6},
                        "ripple": {"measured": 2.218, "model": 2.232}}}
    for key, value in over.items():
        part, name, field = key.split("__")
        data[part][name][field] = value
    return data


@pytest.mark.parametrize("over, reason", [
    ({}, None),
    ({"parameters__crankshaft.inertia__sigma": 0.05}, "crankshaft.inertia"),
    ({"parameters__cranking.wheel_tdc_deg__value": 0.2}, None),     # an angle near 0: fine
    ({"parameters__cranking.wheel_tdc_deg__sigma": 42.0}, "wheel_tdc_deg"),
    ({"figures__dips_per_cycle__measured": 12}, "12 compression dips"),
    ({"figures__ripple__model": 1.04}, "speed ripple"),
    ({"figures__ripple__measured": 1.4}, "speed ripple"),
])
def test_adequacy_of_a_cranking_fit(over, reason):
    """Each criterion on its own, at the measured values of a good and a wrong-wheel fit."""
    from fpem.measurements.cranking_report import adequacy
    verdict = adequacy(_fit_data(**over))
    assert verdict["adequate"] is (reason is None)
    if reason is not None:
        assert len(verdict["why"]) == 1 and reason in verdict["why"][0]


def test_no_dips_are_expected_with_the_plugs_out():
    from fpem.measurements.cranking_report import adequacy
    data = _fit_data(figures__dips_per_cycle__measured=3)
    data["figures"]["dips_per_cycle"]["model"] = 0
    data["plugs"] = "out"
    assert adequacy(data)["adequate"] is True


@pytest.mark.parametrize("fits, adequate", [(True, True), (None, True), (False, False)])
def test_a_capture_of_another_wheel_is_not_adequate(fits, adequate):
    """The wheel check's verdict joins the fit's: a capture whose tooth count is not the
    wheel's makes the fit not adequate; one too short to tell leaves it to the rest."""
    from fpem.measurements.cranking_report import adequacy
    data = _fit_data()
    data["wheel_check"] = {"fits": fits, "why": "its tooth intervals repeat every 32 teeth"}
    verdict = adequacy(data)
    assert verdict["adequate"] is adequate
    assert (not adequate) == any("--wheel" in w and "32 teeth" in w for w in verdict["why"])
