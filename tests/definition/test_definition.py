"""Engine definition format: loading, per-cylinder overrides and every validation rule."""

import copy
import math
from pathlib import Path

import numpy as np
import pytest

import fpem
from fpem.cli import main as cli_main
from fpem.definition import EngineDefinitionError

from shipped_paths import ENGINE_FILES, ENGINES_DIR

BASE = {
    "schema": 1,
    "name": "test-single",
    "title": "A test single",
    "crankshaft": {"radius": 0.05, "inertia": 0.1, "mass": 10.0},
    "rod": {"length": 0.15, "mass": 0.6},
    "piston": {"mass": 0.5, "bore": 0.08},
    "cylinder": [{"throw_deg": 0.0}],
}


def variant(**changes):
    data = copy.deepcopy(BASE)
    for dotted, value in changes.items():
        node = data
        parts = dotted.split("__")
        for part in parts[:-1]:
            node = node[int(part)] if part.isdigit() else node[part]
        if value is _DELETE:
            del node[parts[-1]]
        else:
            node[parts[-1]] = value
    return data


_DELETE = object()


def error_of(data, source="engine.toml") -> EngineDefinitionError:
    with pytest.raises(EngineDefinitionError) as info:
        fpem.engine_from_dict(data, source=source)
    return info.value


def test_every_shipped_engine_loads():
    assert len(ENGINE_FILES) >= 6
    names = set()
    for path in ENGINE_FILES:
        engine = fpem.load_engine(path)
        assert engine.n_cylinders == len(engine.cylinders) >= 1
        assert engine.source == str(path)
        names.add(engine.name)
    assert {"thesis-i4", "thesis-lumped"} <= names


def test_thesis_i4_values_from_table_a1(i4):
    assert i4.crankshaft.radius == 0.051
    assert i4.crankshaft.mass == 11.0
    assert [c.throw_deg for c in i4.cylinders] == [0.0, 180.0, 180.0, 0.0]
    assert i4.firing_order == (1, 3, 4, 2)
    for c in i4.cylinders:
        assert (c.rod.length, c.rod.mass, c.piston.mass) == (0.145, 0.6, 0.5)
    displacement = sum(c.piston.area * 2 * i4.crankshaft.radius for c in i4.cylinders)
    assert displacement == pytest.approx(1294e-6, rel=1e-5)      # Table A.1: 1294 cc


def test_lumped_crank_com_on_half_radius(lumped):
    assert lumped.crankshaft.com_radius == pytest.approx(lumped.crankshaft.radius / 2)  # eq. 3.4


def test_every_value_not_in_the_thesis_is_an_assumption():
    for path in ENGINE_FILES:
        engine = fpem.load_engine(path)
        for key in ("crankshaft.inertia", "rod.inertia", "piston.bore"):
            assert key in engine.assumptions, f"{path.name}: {key} lacks an assumption"


def test_defaults_filled():
    e = fpem.engine_from_dict(BASE)
    c = e.cylinders[0]
    assert c.rod.com_from_big_end == pytest.approx(0.075)
    assert c.rod.inertia == pytest.approx(0.6 * 0.15 ** 2 / 12)
    assert c.piston.pin_offset == 0.0 and c.bank_deg == 0.0
    assert e.crankshaft.com_radius == 0.0 and e.firing_order is None


def test_per_cylinder_overrides():
    data = variant(cylinder=[{"throw_deg": 0.0},
                             {"throw_deg": 180.0, "rod": {"mass": 0.7},
                              "piston": {"pin_offset": 0.001}}])
    e = fpem.engine_from_dict(data)
    assert e.cylinders[0].rod.mass == 0.6 and e.cylinders[1].rod.mass == 0.7
    assert e.cylinders[1].rod.length == 0.15
    assert e.cylinders[1].piston.pin_offset == 0.001 and e.cylinders[0].piston.pin_offset == 0.0
    assert list(e.arrays.rod_mass) == [0.6, 0.7]


def test_engine_is_frozen_and_hashable():
    e = fpem.engine_from_dict(BASE)
    with pytest.raises(AttributeError):
        e.name = "other"
    assert hash(e) == hash(fpem.engine_from_dict(BASE))


def test_with_changes_revalidates():
    e = fpem.engine_from_dict(BASE)
    longer = e.with_changes(rod={"length": 0.2})
    assert longer.cylinders[0].rod.length == 0.2 and e.cylinders[0].rod.length == 0.15
    with pytest.raises(EngineDefinitionError, match="cannot reach"):
        e.with_changes(crankshaft={"radius": 0.16})


def test_a_changed_rod_length_derives_the_values_the_file_did_not_give():
    """BASE gives no rod CoM or inertia: a longer rod moves its CoM to the new middle and
    has the new m l^2 / 12 (tests/sweep checks the same through the sweep's to_dict)."""
    e = fpem.engine_from_dict(BASE)
    assert e.cylinders[0].rod.derived == {"com_from_big_end", "inertia"}
    assert "inertia" not in e.to_dict()["rod"] and "com_from_big_end" not in e.to_dict()["rod"]
    rod = e.with_changes(rod={"length": 0.2}).cylinders[0].rod
    assert rod.com_from_big_end == 0.1
    assert rod.inertia == pytest.approx(0.6 * 0.2 ** 2 / 12, rel=1e-15)
    assert rod.derived == e.cylinders[0].rod.derived
    heavier = e.with_changes(rod={"mass": 0.9}).cylinders[0].rod
    assert heavier.inertia == pytest.approx(0.9 * 0.15 ** 2 / 12, rel=1e-15)
    # a value the file gives stays as given
    given = fpem.engine_from_dict(variant(rod__inertia=2e-3)).with_changes(rod={"length": 0.2})
    assert given.cylinders[0].rod.inertia == 2e-3
    assert given.cylinders[0].rod.com_from_big_end == 0.1
    # every value, derived ones too, when asked for
    full = e.to_dict(derived=True)
    assert full["rod"]["inertia"] == e.cylinders[0].rod.inertia
    assert full["cylinder"][0]["rod"]["com_from_big_end"] == 0.075


def test_with_changes_keeps_the_other_per_cylinder_overrides():
    """A change of rod.length applies to every cylinder; cylinder 2's own rod mass and
    piston bore, and cylinder 3's own inertia, survive it (and round-trip through to_dict)."""
    data = variant(cylinder=[{"throw_deg": 0.0}, {"throw_deg": 180.0, "rod": {"mass": 0.7},
                                                   "piston": {"bore": 0.081}},
                             {"throw_deg": 90.0, "rod": {"length": 0.16, "inertia": 1.5e-3}}])
    e = fpem.engine_from_dict(data)
    again = fpem.engine_from_dict(e.to_dict())
    assert again == e and [c.rod.derived for c in again.cylinders] == \
        [c.rod.derived for c in e.cylinders]
    changed = e.with_changes(rod={"length": 0.17})
    rods = [c.rod for c in changed.cylinders]
    assert [r.length for r in rods] == [0.17] * 3
    assert [r.mass for r in rods] == [0.6, 0.7, 0.6]
    assert [r.com_from_big_end for r in rods] == [0.085] * 3
    assert rods[1].inertia == pytest.approx(0.7 * 0.17 ** 2 / 12, rel=1e-15)
    assert rods[2].inertia == 1.5e-3
    assert [c.piston.bore for c in changed.cylinders] == [0.08, 0.081, 0.08]
    bigger = e.with_changes(piston={"bore": 0.09})
    assert [c.piston.bore for c in bigger.cylinders] == [0.09] * 3
    assert [c.rod.mass for c in bigger.cylinders] == [0.6, 0.7, 0.6]


# ------------------------------------------------------------------ every validation rule

@pytest.mark.parametrize("data, key, message", [
    (variant(crankshaft__raduis=0.05), "crankshaft.raduis", "did you mean 'radius'"),
    (variant(colour="red"), "colour", "unknown key"),
    (variant(cylinder__0__throw=0.0), "cylinder[1].throw", "did you mean 'throw_deg'"),
    (variant(rod__lenght=0.15), "rod.lenght", "did you mean 'length'"),
])
def test_unknown_keys_suggest_the_nearest(data, key, message):
    err = error_of(data)
    assert err.key == key and message in str(err)
    assert str(err).startswith("engine.toml: ")


@pytest.mark.parametrize("data, key", [
    (variant(name=_DELETE), "name"),
    (variant(schema=_DELETE), "schema"),
    (variant(crankshaft__radius=_DELETE), "crankshaft.radius"),
    (variant(crankshaft__inertia=_DELETE), "crankshaft.inertia"),
    (variant(rod__mass=_DELETE), "rod.mass"),
    (variant(piston__bore=_DELETE), "piston.bore"),
    (variant(cylinder__0__throw_deg=_DELETE), "cylinder[1].throw_deg"),
    (variant(crankshaft=_DELETE), "crankshaft"),
    (variant(cylinder=_DELETE), "cylinder"),
])
def test_missing_keys(data, key):
    err = error_of(data)
    assert err.key == key and "missing" in str(err)


@pytest.mark.parametrize("data, key, message", [
    (variant(crankshaft__radius="0.05"), "crankshaft.radius", "must be a number"),
    (variant(crankshaft__radius=True), "crankshaft.radius", "must be a number"),
    (variant(schema=1.0), "schema", "must be an integer"),
    (variant(name=3), "name", "must be a string"),
    (variant(firing_order=[1.0]), "firing_order[1]", "must be an integer"),
    (variant(firing_order=1), "firing_order", "must be an array"),
    (variant(rod=[1, 2]), "rod", "must be a table"),
    (variant(cylinder={"throw_deg": 0.0}), "cylinder", "array of tables"),
])
def test_wrong_types(data, key, message):
    err = error_of(data)
    assert err.key == key and message in str(err)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_nan_and_infinite_values(value):
    err = error_of(variant(cylinder__0__throw_deg=value))
    assert err.key == "cylinder[1].throw_deg" and "finite" in str(err)


@pytest.mark.parametrize("key", ["crankshaft__radius", "crankshaft__inertia", "crankshaft__mass",
                                 "rod__length", "rod__mass", "rod__inertia", "piston__mass",
                                 "piston__bore"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_lengths_masses_bores_inertias(key, value):
    err = error_of(variant(**{key: value}))
    assert err.key == key.replace("__", ".") and "must be positive" in str(err)


def test_negative_com_radius():
    err = error_of(variant(crankshaft__com_radius=-0.01))
    assert err.key == "crankshaft.com_radius" and "negative" in str(err)


@pytest.mark.parametrize("length, offset", [(0.05, 0.0), (0.04, 0.0), (0.055, 0.005)])
def test_rod_that_cannot_reach(length, offset):
    err = error_of(variant(rod__length=length, piston__pin_offset=offset))
    assert err.key == "rod.length" and "cannot reach" in str(err)


def test_rod_that_cannot_reach_names_the_cylinder_override():
    data = variant(cylinder=[{"throw_deg": 0.0}, {"throw_deg": 180.0, "rod": {"length": 0.05}}])
    err = error_of(data)
    assert err.key == "cylinder[2].rod.length" and "cannot reach" in str(err)


def test_crank_inertia_below_mass_times_com_radius_squared():
    err = error_of(variant(crankshaft__com_radius=0.2))     # 10 * 0.04 = 0.4 > 0.1
    assert err.key == "crankshaft.inertia" and "mass * com_radius^2" in str(err)


def test_com_radius_needs_mass():
    err = error_of(variant(crankshaft__mass=_DELETE, crankshaft__com_radius=0.01))
    assert err.key == "crankshaft.mass"


@pytest.mark.parametrize("order", [[1, 1], [1, 3], [2], [0, 1], [1, 2, 3]])
def test_firing_order_not_a_permutation(order):
    data = variant(cylinder=[{"throw_deg": 0.0}, {"throw_deg": 180.0}], firing_order=order)
    err = error_of(data)
    assert err.key == "firing_order" and "not a permutation" in str(err)


def test_uneven_firing_is_legal():
    data = variant(cylinder=[{"throw_deg": 0.0}, {"throw_deg": 90.0, "bank_deg": 45.0}],
                   firing_order=[2, 1])
    assert fpem.engine_from_dict(data).firing_order == (2, 1)


def test_schema_version_and_name():
    assert "unsupported schema" in str(error_of(variant(schema=2)))
    err = error_of(variant(name="Thesis I4"))
    assert err.key == "name" and "identifier" in str(err)


def test_cylinder_one_is_the_reference():
    data = variant(cylinder=[{"throw_deg": 10.0}])
    assert error_of(data).key == "cylinder[1].throw_deg"
    data = variant(cylinder=[{"throw_deg": 0.0, "bank_deg": 30.0}])
    assert error_of(data).key == "cylinder[1].bank_deg"


def test_no_cylinders():
    assert error_of(variant(cylinder=[])).key == "cylinder"


def test_com_beyond_rod():
    err = error_of(variant(rod__com_from_big_end=0.2))
    assert err.key == "rod.com_from_big_end" and "beyond" in str(err)


def test_assumption_must_name_an_existing_value():
    err = error_of(variant(assumptions={"rod.inertia": "not in the file"}))
    assert err.key == "assumptions.rod.inertia"
    err = error_of(variant(assumptions={"rod.mass": ""}))
    assert "non-empty" in str(err)
    ok = fpem.engine_from_dict(variant(assumptions={"rod.mass": "typical",
                                                    "cylinder[1].throw_deg": "reference"}))
    assert ok.assumptions["rod.mass"] == "typical"
    # an indexed part names a cylinder of the file (it has one), or fails
    for key in ("cylinder[5].throw_deg", "cylinder[0].throw_deg", "cylinder[1].bogus",
                "rod[1].mass"):
        err = error_of(variant(assumptions={key: "reference"}))
        assert err.key == f"assumptions.{key}", key


# ------------------------------------------------------------------ files and the CLI

def test_file_errors_name_the_file(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(EngineDefinitionError, match="nope.toml: no such file"):
        fpem.load_engine(missing)
    bad = tmp_path / "bad.toml"
    bad.write_text("schema = 1\nname = \n")
    with pytest.raises(EngineDefinitionError, match="bad.toml: TOML syntax error"):
        fpem.load_engine(bad)
    typo = tmp_path / "typo.toml"
    typo.write_text((ENGINES_DIR / "thesis_i4.toml").read_text().replace("radius =", "raduis =",
                                                                          1))
    with pytest.raises(EngineDefinitionError) as info:
        fpem.load_engine(typo)
    assert str(info.value).startswith(f"{typo}: crankshaft.raduis: unknown key")
    assert "did you mean 'radius'" in str(info.value)


def test_cli_prints_the_message_without_traceback_and_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((ENGINES_DIR / "thesis_i4.toml").read_text().replace("length = 0.145",
                                                                        "length = 0.04"))
    code = cli_main(["generate", str(bad), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("fpem: error: ") and "rod.length" in err and str(bad) in err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_to_dict_round_trips_every_shipped_engine():
    for path in ENGINE_FILES:
        engine = fpem.load_engine(path)
        again = fpem.engine_from_dict(engine.to_dict(), source=engine.source)
        assert again == engine
        assert dict(again.sections) == dict(engine.sections)


def test_python_dash_m_reports_usage_errors_without_traceback():
    """``python -m fpem.cli`` runs cli.py as __main__: the UsageError a sub-command raises
    must still be the class main() catches."""
    import subprocess
    import sys
    root = ENGINES_DIR.parent.parent
    for module in ("fpem", "fpem.cli"):
        done = subprocess.run([sys.executable, "-m", module, "simulate", "--scenario", "nope"],
                              cwd=root, capture_output=True, text=True, timeout=120)
        assert done.returncode == 2, done.stderr
        assert done.stderr.startswith("fpem: error: unknown scenario 'nope'")
        assert "Traceback" not in done.stderr


def test_out_that_is_a_file_is_bad_input(tmp_path, capsys):
    target = tmp_path / "a_file"
    target.write_text("keep me")
    code = cli_main(["validate", "--engine", str(ENGINES_DIR / "single_offset.toml"),
                     "--out", str(target)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("fpem: error: ") and "Traceback" not in err
    assert target.read_text() == "keep me"


def test_tdc_and_firing_angles_stay_in_their_ranges(engine):
    from fpem.mechanism.phasing import firing_angles, tdc_angles
    tdc, fire = tdc_angles(engine), firing_angles(engine)
    assert np.all((tdc >= 0) & (tdc < 2 * np.pi))
    assert np.all((fire >= 0) & (fire < 4 * np.pi))
    # each firing angle is one of the cylinder's two TDCs
    assert np.allclose(np.mod(fire - tdc + 1e-9, 2 * np.pi), 1e-9, atol=1e-9)


def test_every_shipped_engine_pickles():
    """An Engine goes to worker processes (simulate_batch's workers) and comes back equal:
    every field, its sections still read-only views."""
    import pickle
    from types import MappingProxyType
    for path in sorted(ENGINES_DIR.glob("*.toml")):
        e = fpem.load_engine(path)
        back = pickle.loads(pickle.dumps(e))
        assert back == e and back.to_dict() == e.to_dict(), path.name
        assert isinstance(back.sections, MappingProxyType), path.name
        assert all(isinstance(v, MappingProxyType) for v in back.sections.values()), path.name
