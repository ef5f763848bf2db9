"""The four rigid-body references of ``fpem validate`` and the reasons for their tolerances.

Each :class:`ReferenceSpec` names a reference, builds it from the generated model files and
carries its tolerances with the reason written beside each (the reference's known floor).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from fpem.definition import Engine

__all__ = [
    "ReferenceSpec", "REFERENCES", "SOFT_IMPEDANCE_DEFICIT", "HARD_CONSTRAINT_FLOOR",
]


#: Relative floor (of the mean speed, or of the crank angle travelled) of a hard-constraint
#: reference's trajectory: the proximal solver's bias is O(mu) with mu = 1e-10 and its
#: pointwise floor ~1e-15 of max|theta''|; 1e-12 of the scale bounds both over a run.
HARD_CONSTRAINT_FLOOR = 1e-12


@dataclass(frozen=True)
class ReferenceSpec:
    """One reference simulator and the tolerances that belong to its known floor.

    Attributes
    ----------
    name : str
        Report name (``"pinocchio-urdf"``, ...).
    module, cls : str
        Where the class lives and its name.
    kwargs : dict
        Constructor keywords besides the engine.
    accel_rel, accel_reason : float, str
        Tolerance of the pointwise crank acceleration, relative to max|theta''|.
    force_rel, force_reason : float, str
        Tolerance of the joint reactions, relative to max|force| of each quantity.
    theta_abs, theta_reason : float, str
        Crank-angle tolerance of a 1 s RK4 run at dt = 1e-5 s against the tight FPEM, rad
        (NaN for ``soft_loops``: derived for every run instead).
    simulate : bool
        Whether the trajectory checks run on this reference.  ``mujoco-exact`` is a
        pointwise path only: MuJoCo's ``simulate`` integrates its soft dynamics for both
        paths, so its trajectories are those of ``mujoco-soft``.
    whole_engine : bool
        Whether the whole-engine checks run on it (one reference per simulator family:
        those runs are long, and the second path of a family adds nothing the mechanism
        checks do not cover).
    floor_from : str
        For a reference with a constraint floor of its own (MuJoCo's soft loops): the
        reference whose values at the same states measure that floor (``mujoco-exact``,
        the hard KKT system of the same file).  The pointwise tolerances are then
        ``max|ref - floor_from| + floor_from's tolerance`` (triangle inequality: a correct
        FPEM passes whenever it passes against ``floor_from``) instead of ``accel_rel`` and
        ``force_rel``; the floor itself must stay below ``floor_limit`` (relative).
    floor_limit : float
        Largest relative floor accepted (``floor_from`` only).
    soft_loops : bool
        The loops are soft with a time constant that ``simulate(timeconst=)`` sets
        (MuJoCo): the trajectory tolerances are derived for every run from the run at
        dt / 2 with that time constant held and the run with it doubled
        (:mod:`fpem.validation.trajectory_tolerance`) instead of ``theta_abs``.
    derived_tolerances : bool
        Whether the trajectory checks derive tolerance terms for this reference (False for
        the FPEM in a reference's place in the sensitivity self-test: only its error, the
        FPEM's move, is used).
    """

    name: str
    module: str
    cls: str
    kwargs: dict
    accel_rel: float
    accel_reason: str
    force_rel: float
    force_reason: str
    theta_abs: float
    theta_reason: str
    simulate: bool = True
    whole_engine: bool = False
    floor_from: str = ""
    floor_limit: float = 0.0
    soft_loops: bool = False
    derived_tolerances: bool = True

    @property
    def model_kind(self) -> str:
        """The model file this reference reads: ``"urdf"`` or ``"mjcf"``."""
        return "urdf" if self.kwargs.get("source") == "urdf" else "mjcf"

    def build(self, engine: Engine, model_files: dict | None = None):
        """Construct the reference for ``engine`` (imports the simulator lazily), from the
        file ``model_files[self.model_kind]`` when given, else from the model generated in
        memory."""
        mod = importlib.import_module(self.module)
        kwargs = dict(self.kwargs)
        if model_files and self.model_kind in model_files:
            kwargs["model_path"] = model_files[self.model_kind]
        return getattr(mod, self.cls)(engine, **kwargs)


_PIN_ACCEL = ("Pinocchio constraintDynamics, proximal: measured floor ~1e-15 of max|theta''| "
              "(every shipped engine); 1e-9 bounds the proximal bias, which is O(mu) with "
              "mu <= 1e-10")


_PIN_FORCE = ("constraint forces of the same proximal solve: floor ~1e-15 (measured); "
              "1e-9 bounds the O(mu) bias, as for the acceleration")


_PIN_THETA = ("RK4, dt = 1e-5 s, 1 s at 3000 rpm: measured 2.6e-10 rad on thesis_i4 against "
              "the FPEM at rtol 3e-14 (whose own error is ~2e-11 rad); truncation O(dt^4) "
              "plus Baumgarte loop closure at ~1e-13 m; 1e-8 leaves a factor of ~40")


#: Relative impedance deficit of the MJCF's loops: 1 - d at solimp 0.9999.
SOFT_IMPEDANCE_DEFICIT = 1e-4

_MJ_SOFT_ACCEL = ("MuJoCo soft constraints: tolerance = the soft floor measured at these very "
                  "states against mujoco-exact (the hard KKT system of the same file) + "
                  "mujoco-exact's 1e-10 x max|theta''|; by the triangle inequality a correct "
                  "FPEM cannot fail it, and an FPEM error above twice the floor cannot pass; "
                  "error / tolerance therefore sits at 1.0 by construction (the error is the "
                  "same floor), so this row adds no power of its own to mujoco-exact's")


_MJ_SOFT_FORCE = ("MuJoCo soft constraints: tolerance = max|soft - exact| of this quantity at "
                  "these states (the floor measured against mujoco-exact) + mujoco-exact's "
                  "1e-9 x max|force|, as for the acceleration; at 1.0 by construction, no "
                  "power of its own beyond mujoco-exact's")


_MJ_SOFT_THETA = ("MuJoCo RK4, dt = 1e-5 s, soft loops: derived for this run, e_fpem + 2 e_step "
                  "+ e_model (the FPEM's own error; MuJoCo at dt/2 with the loops' time "
                  "constant held; the time constant doubled, plus both runs' step errors)")


_MJ_EXACT_ACCEL = ("KKT system from MuJoCo's own mass matrix, bias and Jacobians: floor "
                   "~3e-15 (measured); 1e-10 checks the model file, not the solver")


_MJ_EXACT_FORCE = ("multipliers of the same exact KKT solve: floor ~1e-15; 1e-9 as for "
                   "Pinocchio")


_MJ_EXACT_THETA = ("not simulated: MuJoCo integrates its soft dynamics on both paths, so "
                   "the trajectories are mujoco-soft's")


#: The four references of every run, in report order.
REFERENCES: tuple[ReferenceSpec, ...] = (
    ReferenceSpec("pinocchio-urdf", "reference_sims.pinocchio_engine", "PinocchioEngine",
                  {"source": "urdf"}, 1e-9, _PIN_ACCEL, 1e-9, _PIN_FORCE, 1e-8, _PIN_THETA,
                  whole_engine=True),
    ReferenceSpec("pinocchio-mjcf", "reference_sims.pinocchio_engine", "PinocchioEngine",
                  {"source": "mjcf"}, 1e-9, _PIN_ACCEL, 1e-9, _PIN_FORCE, 1e-8, _PIN_THETA),
    ReferenceSpec("mujoco-soft", "reference_sims.mujoco_engine", "MujocoEngine",
                  {"path": "soft"}, float("nan"), _MJ_SOFT_ACCEL, float("nan"), _MJ_SOFT_FORCE,
                  float("nan"), _MJ_SOFT_THETA, whole_engine=True, floor_from="mujoco-exact",
                  floor_limit=10 * SOFT_IMPEDANCE_DEFICIT, soft_loops=True),
    ReferenceSpec("mujoco-exact", "reference_sims.mujoco_engine", "MujocoEngine",
                  {"path": "exact"}, 1e-10, _MJ_EXACT_ACCEL, 1e-9, _MJ_EXACT_FORCE, 1e-5,
                  _MJ_EXACT_THETA, simulate=False),
)
