"""The Cantera family: the FPEM's cylinder against the first-law cylinder."""

import pytest

import fpem
from fpem.engine.params import EngineParams
from fpem.definition import engine_from_dict
from fpem.validation import cantera_checks
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def i4():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


@pytest.mark.slow
def test_rows_of_one_point_and_a_gross_error(i4):
    """Part load of thesis_i4: every row present with a derived tolerance, every row but the
    residual fraction required, and all of them passed (measured: peak 36.2 against 34.8
    bar, reach 5.5 bar; closed-part IMEP 6.75 against 6.43 bar, reach 2.0 bar; the
    exponents 1.310 and 1.340 inside the reference's 1.303-1.344 and 1.315-1.346); the
    FPEM's heating value x 1.5 (the reference keeps the truth) puts peak pressure and IMEP
    outside the box."""
    cache = {}
    point = cantera_checks.compare_point(i4, i4, "part-load", *cantera_checks.PART_LOAD,
                                         cache=cache)
    rows = {r.name: r for r in cantera_checks.cantera_rows(point)}
    assert set(rows) == {f"cantera-part-load-{k}" for k in (
        "compression-exponent", "expansion-exponent", "peak-pressure", "peak-angle-deg",
        "closed-imep", "residual-fraction", "motored-compression", "motored-expansion")}
    assert {n for n, r in rows.items() if not r.required} == {
        "cantera-part-load-residual-fraction"}
    assert all(r.passed for n, r in rows.items() if r.required)
    assert 1.28 < point["compression"]["lo"] < point["compression"]["hi"] < 1.36
    # the box's expansion exponent: the burnt gas's own isentrope, below the with-wall range
    gas, wall = point["burnt_gas"], point["expansion"]
    assert 1.19 < gas["lo"] < gas["hi"] < 1.25 < wall["lo"]
    data = i4.to_dict()
    data["combustion"]["heating_value"] *= 1.5
    wrong = engine_from_dict(data)
    bad = {r.name: r for r in cantera_checks.cantera_rows(cantera_checks.compare_point(
        i4, wrong, "part-load", *cantera_checks.PART_LOAD, cache=cache))}
    assert not bad["cantera-part-load-peak-pressure"].passed
    assert not bad["cantera-part-load-closed-imep"].passed


def test_an_engine_without_spark_is_compared_at_its_calibrated_spark():
    """No [spark] and no combustion.spark_advance_deg: the family takes the spark the runs
    take (the map calibrated on the model), not a missing constant."""
    from fpem.engine.params import EngineParams, calibrated_spark_map
    from fpem.validation.cantera_checks import _spark_deg
    data = fpem.load_engine(ENGINES_DIR / "single_offset.toml").to_dict()
    data.pop("spark")
    data["combustion"].pop("spark_advance_deg", None)
    data["assumptions"] = {k: v for k, v in data.get("assumptions", {}).items()
                           if not k.startswith("spark.")}
    eng = fpem.engine_from_dict(data, source="single_offset without spark")
    want = float(calibrated_spark_map(EngineParams.from_engine(eng))(0.0, 150.0, 60e3))
    assert _spark_deg(eng, 60e3, 150.0) == want        # the same map evaluated: exact


def _adiabat_rows(ref_engine, fpem_engine, charge=None, p_man=40e3, omega=75.0):
    """The motored-stroke rows alone (no Cantera property tables: the adiabat is the
    reference's first law with a constant gamma)."""
    from reference_sims.cantera_cylinder import CanteraCylinder
    ref = CanteraCylinder(ref_engine)
    charge = charge or EngineParams.from_engine(fpem_engine, "b").charge
    spark = cantera_checks._spark_deg(ref_engine, p_man, omega)
    pts = cantera_checks._adiabat_points(ref, ref_engine, fpem_engine, p_man, omega, spark,
                                         charge, {}, "t")
    return {k: v["error"] / v["scale"] for k, v in pts.items()}


@pytest.mark.parametrize("name", ["thesis_i4", "v6_60", "inline3", "flat_twin",
                                  "single_offset", "thesis_lumped"])
def test_the_motored_strokes_are_the_adiabats_of_the_definition(name):
    """Every shipped engine's misfire trace is the ideal-gas adiabat of its k_c (IVC to
    theta_c and on to EVO: the unburnt charge), within the tolerance (measured
    6e-14..1e-13)."""
    eng = fpem.load_engine(ENGINES_DIR / f"{name}.toml")
    err = _adiabat_rows(eng, eng)
    assert max(err.values()) < cantera_checks.ADIABAT_REL_TOL


@pytest.mark.parametrize("key, strokes, least", [
    ("polytropic_compression", ("compression", "expansion"), 0.01),
    ("compression_ratio", ("compression", "expansion"), 0.005)])
def test_a_half_percent_error_of_the_fpem_fails_the_adiabat(i4, key, strokes, least):
    """The FPEM given its compression exponent or compression ratio x 1.005 (the reference
    keeps the truth): off by more than 1e-3 (measured 1.4 % and 0.62 %), seven orders above
    the tolerance.  (The misfire trace no longer reads ``k_e``, the burnt gas's exponent.)"""
    data = i4.to_dict()
    data["combustion"][key] *= 1.005
    err = _adiabat_rows(i4, engine_from_dict(data, source="perturbed"))
    for stroke in strokes:
        assert err[stroke] > least
    assert err["compression"] < cantera_checks.ADIABAT_REL_TOL or "compression" in strokes


def test_the_compression_with_the_expansion_exponent_fails(i4):
    """The bug of issue 25: ChargeModel's compression polytrope with k_e instead of k_c."""
    import copy
    charge = copy.copy(EngineParams.from_engine(i4, "b").charge)   # not the shared one
    charge.model = copy.copy(charge.model)
    charge.model._kc = charge.model._ke
    err = _adiabat_rows(i4, i4, charge=charge)
    assert err["compression"] > 0.05
