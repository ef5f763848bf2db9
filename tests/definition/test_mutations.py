"""Property test: randomly mutated shipped engine dictionaries.

Whatever is done to a valid definition — a key deleted, a value of the wrong type, NaN,
+-inf, a huge or a tiny number — ``engine_from_dict`` either raises
:class:`EngineDefinitionError` (nothing else may escape) or returns an engine whose
mechanism gives finite results.
"""

import copy
import tomllib

import numpy as np

import fpem
import fpem.engine  # noqa: F401  (registers the engine sections)
from fpem.definition import EngineDefinitionError

from shipped_paths import ENGINE_FILES

try:
    from hypothesis import HealthCheck, event, given, settings, strategies as st
except ImportError as err:   # a required dependency must fail, never skip
    raise ImportError("hypothesis is required by tests/definition/test_mutations.py") from err

SHIPPED = [tomllib.loads(p.read_text(encoding="utf-8")) for p in ENGINE_FILES]

#: Replacement values: wrong types, non-finite, huge, tiny, zero, negative and integers
#: that do not fit a float.
BAD_VALUES = [float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e-308, 5e-324,
              0.0, -1.0, 1e12, 1e30, 10 ** 400, -(10 ** 400), 0, 7, True, "0.1", "", [],
              [1.0, float("nan")], {}, {"x": 1}, None]


def _paths(node, prefix=()):
    """Every key path of a nested dict/list, tables and leaves alike."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for key, value in items:
        yield prefix + (key,)
        if isinstance(value, (dict, list)):
            yield from _paths(value, prefix + (key,))


def _mutate(data, path, action, value):
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    key = path[-1]
    if action == "delete":
        del parent[key]
    elif action == "scale" and isinstance(parent[key], float):
        parent[key] = parent[key] * value
    else:
        parent[key] = copy.deepcopy(value)   # the lists and tables of BAD_VALUES are shared


@st.composite
def mutated(draw):
    data = copy.deepcopy(draw(st.sampled_from(SHIPPED)))
    for _ in range(draw(st.integers(1, 2))):
        paths = list(_paths(data))
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        action = draw(st.sampled_from(["delete", "replace", "scale"]))
        value = draw(st.sampled_from(BAD_VALUES)) if action == "replace" else \
            draw(st.sampled_from([1e300, 1e30, 1e6, 1.001, 0.999, 1e-6, 1e-30, 1e-300, -1.0]))
        _mutate(data, path, action, value)
    return data


def _finite_mechanism(engine):
    """Crank acceleration and every joint reaction at states over a turn are finite."""
    theta = np.linspace(0.0, 4 * np.pi, 17)
    omega = np.linspace(-600.0, 600.0, 17)
    forces = np.full(engine.n_cylinders, 2.0e4)
    acc = fpem.crank_acceleration(engine, theta, omega, 50.0, forces)
    assert np.all(np.isfinite(acc)), engine.to_dict()
    r = fpem.joint_reactions(engine, theta, omega, 50.0, forces)
    for name in ("piston_pin", "crank_pin", "side_thrust", "rod_tension", "rod_axial_force",
                 "main_bearing"):
        assert np.all(np.isfinite(getattr(r, name))), (name, engine.to_dict())


def _finite_engine(engine):
    """The whole-engine right-hand side at part and full throttle, idle and high speed."""
    from fpem.engine.march.equations import rhs
    from fpem.engine.commands.inputs import EngineInputs
    from fpem.engine.params import EngineParams
    try:
        params = EngineParams.from_engine(engine)
    except EngineDefinitionError as err:   # e.g. [combustion] without [friction]: named
        assert str(err).startswith("mutated.toml: ") and "\n" not in str(err)
        return
    lo, hi = params.intake.throttle_min_deg, params.intake.throttle_max_deg
    for throttle, p_man, omega in ((lo + 0.05 * (hi - lo), 3.0e4, 80.0),
                                   (lo + 0.9 * (hi - lo), 9.5e4, 600.0)):
        theta = np.linspace(0.0, 4 * np.pi, 9)
        x = np.stack(np.broadcast_arrays(p_man, theta, omega, 1e-6))
        dx = rhs(0.0, x, EngineInputs(throttle=throttle), params)
        assert np.all(np.isfinite(dx)), engine.to_dict()


@settings(max_examples=500, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_only_the_definition_error_escapes_and_accepted_engines_are_finite(data):
    try:
        engine = fpem.engine_from_dict(data, source="mutated.toml")
    except EngineDefinitionError as err:
        text = str(err)
        assert text.startswith("mutated.toml: ") and "\n" not in text
        event(f"rejected: {err.problem[:30]}")
        return
    event("accepted")
    _finite_mechanism(engine)
    if "combustion" in engine.sections:
        _finite_engine(engine)


def test_absurd_magnitudes_name_the_range():
    """The values of issue 8 that used to overflow or give a non-finite acceleration."""
    base = fpem.load_engine(ENGINE_FILES[0]).to_dict()
    for section, key in (("rod", "length"), ("crankshaft", "com_radius"), ("rod", "mass"),
                         ("rod", "inertia"), ("piston", "mass")):
        data = copy.deepcopy(base)
        data[section][key] = 1e308
        for c in data["cylinder"]:
            c.get(section, {}).pop(key, None)
        if key == "com_radius":
            data["crankshaft"].setdefault("mass", 10.0)
        try:
            fpem.engine_from_dict(data, source="absurd.toml")
        except EngineDefinitionError as err:
            assert f"{section}.{key}" in str(err) and "physical range [" in str(err), str(err)
        else:
            raise AssertionError(f"{section}.{key} = 1e308 was accepted")


def test_a_firing_order_that_does_not_fit_one_cycle_is_a_definition_error():
    """Found by the mutation test (and by a new user's inline six): a valid permutation whose
    firings span 720 deg with the layout's throws raised a bare ValueError when the engine
    model or the validation ran; now the file is rejected, with every cylinder's TDCs."""
    data = tomllib.loads((ENGINE_FILES[0].parent / "thesis_i4.toml").read_text())
    data["firing_order"] = [1, 2, 3, 4]
    for keep_combustion in (True, False):
        if not keep_combustion:
            for section in ("combustion", "intake", "fuel", "friction", "load"):
                data.pop(section, None)
            data["assumptions"] = {}
        try:
            fpem.engine_from_dict(data, source="i4.toml")
        except EngineDefinitionError as err:
            assert str(err).startswith("i4.toml: firing_order: [1, 2, 3, 4] does not fit")
            assert "1: 0/360" in str(err) and "2: 180/540" in str(err)
        else:
            raise AssertionError("accepted")
    del data["firing_order"]             # no order and no combustion: nothing fires
    fpem.engine_from_dict(data, source="i4.toml")
