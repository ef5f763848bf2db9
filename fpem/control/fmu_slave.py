"""The FMI 2.0 co-simulation slave of an fpem engine (the script that ``pythonfmu`` packs).

:func:`fpem.control.fmu.build_fmu` puts this file and the engine definition
(``resources/engine.toml``) into the FMU.  The importing tool loads the pythonfmu binary,
which runs this class in a Python interpreter of the importing machine: that machine needs
Python with fpem installed (pythonfmu does not bundle an interpreter or packages).

Variables (FMI names, SI units):

* inputs ``throttle_deg`` (deg), ``spark_advance_deg`` (deg before firing TDC),
  ``load_torque`` (N m, > 0 brakes; replaces the engine's ``[load]`` section);
* outputs ``crank_speed`` (rad/s), ``manifold_pressure`` (Pa), ``crank_angle`` (rad,
  unwrapped), ``fuel_film`` (kg), ``cylinder_pressure[i]`` (Pa) and ``rod_force[i]`` (N,
  force along rod i, > 0 in tension as
  :attr:`fpem.mechanism.closed_form.JointReactions.rod_axial_force`) for every cylinder ``i``;
* parameters: every number of the engine definition, named by its dotted key
  (``crankshaft.inertia``, ``rod.length``, ``intake.throttle_diameter``,
  ``intake.volumetric_efficiency[1]``, ...), start values from the file; changed values are
  validated when initialization ends (an invalid value fails the initialization).

Each ``do_step`` integrates :func:`fpem.engine.rhs` (realization b) over the communication
step with the inputs held at their values at the step's start (scipy ``solve_ivp``, DOP853,
``rtol = 1e-9``).  The initial state is the mean-value steady state at the initial inputs,
crank angle 0 (as :func:`fpem.engine.simulate_engine` starts).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

_UNITS = {"throttle_deg": "deg", "spark_advance_deg": "deg", "load_torque": "N.m",
          "crank_speed": "rad/s", "manifold_pressure": "Pa", "crank_angle": "rad",
          "fuel_film": "kg"}


def _numbers(data: dict) -> dict[str, float]:
    """Dotted key -> value of every number of an engine mapping (lists by ``[k]``, 1-based;
    per-cylinder tables left out: ``rod.*`` and ``piston.*`` change every cylinder)."""
    out = {}
    for section, values in data.items():
        if not isinstance(values, dict) or section in ("assumptions",):
            continue
        for key, value in values.items():
            if isinstance(value, bool):
                continue
            if isinstance(value, (int, float)):
                out[f"{section}.{key}"] = float(value)
            elif isinstance(value, list) and all(isinstance(v, (int, float)) for v in value):
                for k, v in enumerate(value):
                    out[f"{section}.{key}[{k + 1}]"] = float(v)
    return out


def _apply(data: dict, values: dict[str, float]) -> dict:
    """The engine mapping with the dotted-key ``values`` written in (rod/piston: also into
    every cylinder)."""
    for name, value in values.items():
        section, key = name.split(".", 1)
        if key.endswith("]"):
            key, index = key[:-1].split("[")
            data[section][key][int(index) - 1] = value
        else:
            data[section][key] = value
            if section in ("rod", "piston"):
                for cyl in data["cylinder"]:
                    cyl.get(section, {})[key] = value
    return data


class FpemEngine(Fmi2Slave):
    """The whole engine (FPEM, realization b) as an FMI 2.0 co-simulation slave."""

    author = "fpem"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        import tomllib
        from fpem.definition import engine_from_dict
        self._path = Path(self.resources) / "engine.toml"
        self._data = tomllib.loads(self._path.read_text(encoding="utf-8"))
        self._engine = engine_from_dict(self._data, source=str(self._path))
        self.description = f"fpem: {self._engine.title}"
        self._parameters = _numbers(self._engine.to_dict(derived=True))
        self._start_parameters = dict(self._parameters)
        n = self._engine.n_cylinders
        self.throttle_deg, self.spark_advance_deg, self.load_torque = self._start_inputs()
        self.crank_speed = self.manifold_pressure = self.crank_angle = self.fuel_film = 0.0
        self._pressures = np.zeros(n)
        self._rod = np.zeros(n)
        for name, doc in (("throttle_deg", "throttle angle, deg"),
                          ("spark_advance_deg", "spark advance before firing TDC, deg"),
                          ("load_torque", "load torque on the crank (> 0 brakes), N m")):
            self.register_variable(Real(name, causality=Fmi2Causality.input, description=doc,
                                        variability=Fmi2Variability.continuous))
        for name, doc in (("crank_speed", "crank speed, rad/s"),
                          ("manifold_pressure", "intake manifold pressure, Pa"),
                          ("crank_angle", "crank angle (unwrapped), rad"),
                          ("fuel_film", "fuel film mass, kg")):
            self.register_variable(Real(name, causality=Fmi2Causality.output, description=doc))
        for i in range(n):
            self.register_variable(Real(
                f"cylinder_pressure[{i + 1}]", causality=Fmi2Causality.output,
                description=f"pressure in cylinder {i + 1}, Pa",
                getter=lambda i=i: float(self._pressures[i])), nested=False)
        for i in range(n):
            self.register_variable(Real(
                f"rod_force[{i + 1}]", causality=Fmi2Causality.output,
                description=f"force along connecting rod {i + 1} (> 0 tension), N",
                getter=lambda i=i: float(self._rod[i])), nested=False)
        for name in self._parameters:
            self.register_variable(Real(
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                description=f"engine definition key {name} (SI; _deg in deg)",
                getter=lambda name=name: self._parameters[name],
                setter=lambda v, name=name: self._parameters.__setitem__(name, float(v))),
                nested=False)

    def _start_inputs(self):
        """Idle of the definition as start values: the throttle of 75 rad/s at zero load and
        the engine's own spark there (its ``[spark]`` map at that point, as ``fpem steady``);
        an engine without such an idle starts at 10 deg throttle and its spark at 75 rad/s
        and half the ambient pressure."""
        from fpem.control.systems import engine_params, engine_spark, operating_point
        try:
            op = operating_point(self._engine, 75.0, 0.0)
            return float(op.inputs[0]), float(op.inputs[1]), 0.0
        except ValueError:
            params = engine_params(self._engine, "b")
            spark, _ = engine_spark(params, 75.0, 0.5 * params.intake.ambient_pressure)
            return 10.0, spark, 0.0

    def to_xml(self, model_options=None):
        """The model description with units (``UnitDefinitions`` and ``unit`` attributes)."""
        from xml.etree.ElementTree import Element, SubElement
        root = super().to_xml(model_options or {})
        units = {}
        for var in root.iter("ScalarVariable"):
            name = var.get("name")
            unit = _UNITS.get(name)
            if name.startswith("cylinder_pressure"):
                unit = "Pa"
            elif name.startswith("rod_force"):
                unit = "N"
            if unit:
                var.find("Real").set("unit", unit)
                units[unit] = True
        defs = Element("UnitDefinitions")
        for unit in units:
            SubElement(defs, "Unit", name=unit)
        root.insert(list(root).index(root.find("CoSimulation")) + 1, defs)
        # outputs are "calculated" at initialization: FMI 2.0 lists them as InitialUnknowns
        structure = root.find("ModelStructure")
        outputs = structure.find("Outputs")
        if outputs is not None:
            initial = SubElement(structure, "InitialUnknowns")
            for unknown in outputs:
                SubElement(initial, "Unknown", index=unknown.get("index"))
        return root

    def exit_initialization_mode(self):
        from fpem.definition import engine_from_dict
        from fpem.control.systems import engine_params
        # only the changed values: the others stay as the file gave them, or derived
        changed = {k: v for k, v in self._parameters.items()
                   if v != self._start_parameters[k]}
        data = _apply(self._engine.to_dict(), changed)
        self._engine = engine_from_dict(data, source=f"{self._path} (FMU parameters)")
        self._params = engine_params(self._engine, "b")
        self._x = self._steady_state()
        self._update_outputs()

    def _inputs(self):
        from fpem.engine.commands.inputs import EngineInputs
        return EngineInputs(throttle=float(self.throttle_deg),
                            spark_advance_deg=float(self.spark_advance_deg),
                            load_torque=float(self.load_torque))

    def _steady_state(self):
        from fpem.engine.operating.steady import steady_state
        inputs = self._inputs()
        return steady_state(self._params, inputs, float(self.throttle_deg)).state(0.0)

    def do_step(self, current_time, step_size):
        from scipy.integrate import solve_ivp
        from fpem.engine.march.equations import rhs
        inputs = self._inputs()
        sol = solve_ivp(lambda t, x: rhs(t, x, inputs, self._params),
                        (current_time, current_time + step_size), self._x, method="DOP853",
                        rtol=1e-9, atol=[1e-4, 1e-10, 1e-9, 1e-16])
        if not sol.success:
            return False
        self._x = sol.y[:, -1]
        self._update_outputs()
        return True

    def _update_outputs(self):
        from fpem.mechanism.closed_form import joint_reactions
        p_man, theta, omega, m_ff = (float(v) for v in self._x)
        self.manifold_pressure, self.crank_angle = p_man, theta
        self.crank_speed, self.fuel_film = omega, m_ff
        params, inputs = self._params, self._inputs()
        fired = inputs.misfire.fired(params.engine, theta)
        forces = params.piston_forces(inputs, theta, p_man, fired, omega)
        pm = params.pressure_model
        self._pressures = np.asarray(forces / pm.piston_area
                                     + pm.parameters.crankcase_pressure, dtype=float)
        tau = float(params.crank_side_torque(inputs, 0.0, omega))
        self._rod = np.asarray(joint_reactions(params.engine, theta, omega, tau, forces)
                               .rod_axial_force, dtype=float)
