"""The interface every reference simulator implements (docs/conventions.md), and its results.

A reference builds from a model file of an engine (URDF or MJCF, docs/models.md), never from
fpem's equations.  With no file given the model is generated in memory from the definition
(:func:`fpem.modelfiles.files.build_urdf_string` / ``build_mjcf_string``), so any
:class:`~fpem.definition.Engine` works, from a file anywhere on disk or from a dict; a file
passed as ``model_path`` is used as it is, after :func:`check_model_inertias` has compared
its bodies with the definition.  A reference may use :mod:`fpem.definition` (geometry),
:func:`fpem.modelfiles.joint_coordinates` (the q mapping of docs/models.md, to build
consistent states) and :mod:`fpem.mechanism.forcelaw`.

What the adapters share lives here: the model text or file of an engine, the check of a
file's bodies against the definition, the broadcasting and checking of the inputs, the
consistent joint states, the check of what a force law returns and the turn of world
vectors into the cylinder frames.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fpem.definition import Engine
from fpem.interfaces import ForceLaw
from fpem.interfaces import Trajectory
from fpem.modelfiles.layout import JointCoordinates, ModelFileError, body_layout, \
    joint_coordinates, source_label
from fpem.modelfiles.mjcf import build_mjcf_string
from fpem.modelfiles.urdf import build_urdf_string

__all__ = ["ReferenceEngine", "ReferenceReactions", "Trajectory", "ReferenceError",
           "ModelSource", "model_source", "check_model_inertias", "INERTIA_TOLERANCE",
           "axial_component"]


#: How far ``t_end / dt`` may be from a whole number of steps (:meth:`ReferenceEngine.simulate`).
STEP_TOLERANCE = 1e-6


class ReferenceError(RuntimeError):
    """A reference simulation failed: NaN, a loop gap above tolerance, a solver warning."""


#: Relative difference allowed between a body's mass, centre of mass or inertia about the
#: crank axis direction in a model file and the definition.  The files write every number with
#: 12 significant digits (5e-13 relative, docs/models.md); 1e-9 is far above that rounding
#: and far below any real change of a value (a definition edited to 4 digits differs by 1e-4).
INERTIA_TOLERANCE = 1e-9


@dataclass(frozen=True)
class ModelSource:
    """Where a reference's model comes from.

    Attributes
    ----------
    kind : {"urdf", "mjcf"}
    path : Path or None
        The file passed as ``model_path``; None when the model was generated in memory.
    text : str or None
        The generated XML when ``path`` is None.
    label : str
        For messages and reports: the path, or ``"<kind> generated in memory from <source>"``.
    """

    kind: str
    path: Path | None
    text: str | None
    label: str


def model_source(engine: Engine, kind: str, model_path=None, label: str = "") -> ModelSource:
    """The model of ``engine`` a reference loads: the file ``model_path`` if given, else the
    URDF (``kind="urdf"``) or MJCF (``"mjcf"``) generated in memory from the definition.

    Raises
    ------
    ReferenceError
        ``model_path`` is not a file, or the definition cannot be turned into a model (the
        message of :class:`fpem.modelfiles.ModelFileError`, after ``label``).
    ValueError
        For an unknown ``kind``.
    """
    if kind not in ("urdf", "mjcf"):
        raise ValueError(f"kind must be 'urdf' or 'mjcf', got {kind!r}")
    prefix = f"{label}: " if label else ""
    if model_path is not None:
        path = Path(model_path)
        if not path.is_file():
            raise ReferenceError(f"{prefix}model file {path} not found (not a file)")
        return ModelSource(kind, path, None, str(path))
    try:
        text = build_urdf_string(engine) if kind == "urdf" else build_mjcf_string(engine)
    except ModelFileError as err:
        raise ReferenceError(f"{prefix}{err}") from err
    return ModelSource(kind, None, text,
                       f"{kind.upper()} generated in memory from {source_label(engine)}")


def check_model_inertias(engine: Engine, label: str, bodies: dict) -> None:
    """Compare the bodies of a loaded model with the definition (:func:`body_layout`).

    Parameters
    ----------
    engine : Engine
    label : str
        The model's file or label, for the message.
    bodies : dict of str to (float, ndarray, float)
        Body name (``crankshaft``, ``rod_i``, ``piston_i``) -> ``(mass, com, izz)`` as the
        simulator read them: kg; centre of mass (x, y) in the body frame, m; moment of
        inertia about the CoM about z, kg m^2.

    Raises
    ------
    ReferenceError
        A body is missing or one of its values differs from the definition by more than
        :data:`INERTIA_TOLERANCE` (relative); the message names the body and both values.
    """
    for want in body_layout(engine):
        if want.name not in bodies:
            raise ReferenceError(f"{label}: no body {want.name!r} (docs/models.md)")
        mass, com, izz = bodies[want.name]
        com = np.asarray(com, float)[:2]
        rows = (("mass", mass, want.mass, "kg", abs(want.mass)),
                ("centre of mass x", com[0], want.com[0], "m", engine.crankshaft.radius),
                ("centre of mass y", com[1], want.com[1], "m", engine.crankshaft.radius),
                ("inertia about z", izz, want.inertia[2], "kg m^2", abs(want.inertia[2])))
        for what, got, expected, unit, scale in rows:
            if not abs(got - expected) <= INERTIA_TOLERANCE * scale:
                raise ReferenceError(
                    f"{label}: body {want.name} has {what} {got:.12g} {unit}, the definition "
                    f"{engine.source} gives {expected:.12g} {unit}: the file was not made from "
                    "this engine (regenerate it with 'fpem generate', or pass no model_path)")


@dataclass(frozen=True)
class ReferenceReactions:
    """Joint reactions from a reference, same names, frames and signs as
    :class:`fpem.mechanism.JointReactions` (N; cylinder frames; main bearing in world)."""

    piston_pin: np.ndarray      # (..., N, 2) force of rod on piston
    crank_pin: np.ndarray       # (..., N, 2) force of crank on rod
    side_thrust: np.ndarray     # (..., N)
    rod_tension: np.ndarray     # (..., N) thesis translational tension, m_rod |a_CoM|
    main_bearing: np.ndarray | None = None   # (..., 2) world, when the reference gives it
    #: (..., N) force along the rod, tension > 0: the force of the piston on the rod along
    #: the rod's own direction (crank pin to small end) in the simulator's solved pose
    rod_axial_force: np.ndarray | None = None


def axial_component(force_on_rod, crank_pin, small_end) -> np.ndarray:
    """Component of ``force_on_rod`` (force of the piston on the rod, world) along the unit
    vector from ``crank_pin`` to ``small_end`` (world positions): the rod's axial force,
    > 0 in tension.  Arrays of shape (..., 2) or (..., 3); returns shape (...)."""
    axis = np.asarray(small_end, float) - np.asarray(crank_pin, float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    return (np.asarray(force_on_rod, float) * axis).sum(-1)


class ReferenceEngine(abc.ABC):
    """A rigid-body engine built from a model of ``engine`` (generated in memory, or a file)."""

    #: short name used in reports ("pinocchio-urdf", "mujoco-soft", ...)
    name: str = "reference"

    def __init__(self, engine: Engine):
        self.engine = engine

    # ------------------------------------------------------------------ shared helpers

    def _inputs(self, theta, omega, crank_torque, piston_forces):
        """Broadcast the inputs as :func:`fpem.crank_acceleration` does and flatten them.

        Returns
        -------
        shape : tuple
            The broadcast shape ``(...)``.
        theta, omega, crank_torque : ndarray, shape (size,)
        piston_forces : ndarray, shape (size, n_cylinders)

        Raises
        ------
        ValueError
            ``piston_forces`` has no trailing axis of length ``n_cylinders``.
        ReferenceError
            A non-finite input.
        """
        n = self.engine.n_cylinders
        theta = np.asarray(theta, float)
        omega = np.asarray(omega, float)
        tau = np.asarray(crank_torque, float)
        forces = np.asarray(piston_forces, float)
        if forces.ndim == 0 or forces.shape[-1] != n:
            raise ValueError(f"piston_forces must have a trailing axis of length n_cylinders = "
                             f"{n}, got shape {forces.shape}")
        shape = np.broadcast_shapes(theta.shape, omega.shape, tau.shape, forces.shape[:-1])
        size = math.prod(shape)
        flat = lambda x: np.broadcast_to(x, shape).reshape(size)
        th, om, tq = flat(theta), flat(omega), flat(tau)
        fo = np.broadcast_to(forces, shape + (n,)).reshape(size, n)
        for label, x in (("theta", th), ("omega", om), ("crank_torque", tq),
                         ("piston_forces", fo)):
            if not np.all(np.isfinite(x)):
                raise ReferenceError(f"{self.name}: non-finite {label}")
        return shape, th, om, tq, fo

    def _run_length(self, theta0, omega0, t_end, dt, record_every) -> tuple[int, int]:
        """The checked arguments of :meth:`simulate`, alike for every reference.

        Returns
        -------
        n_steps, record_every : int
            ``t_end / dt`` steps; ``record_every`` as an int.

        Raises
        ------
        ReferenceError
            A non-finite ``theta0`` or ``omega0`` (no state to start from).
        ValueError
            ``t_end`` or ``dt`` not positive and finite, ``t_end`` not a whole number of
            steps (the message gives the nearest ``t_end`` that is), or ``record_every`` not
            a whole number >= 1.
        """
        for label, x in (("theta0", theta0), ("omega0", omega0)):
            if not math.isfinite(x):
                raise ReferenceError(f"{self.name}: non-finite {label} = {x!r}")
        if not (math.isfinite(t_end) and math.isfinite(dt) and t_end > 0 and dt > 0):
            raise ValueError(f"{self.name}: t_end and dt must be positive and finite, got "
                             f"t_end = {t_end!r} s, dt = {dt!r} s")
        steps = t_end / dt
        n_steps = round(steps)
        # a millionth of a step: far above the round-off of t_end / dt (2e-16 n for n
        # steps), far below any fraction of a step meant
        if n_steps < 1 or abs(steps - n_steps) > STEP_TOLERANCE:
            nearest = max(n_steps, 1) * dt
            raise ValueError(f"{self.name}: t_end = {t_end!r} s is not a whole number of steps "
                             f"dt = {dt!r} s ({steps:.6g} steps); give t_end = {nearest:.12g} s")
        if isinstance(record_every, bool) or not float(record_every).is_integer() \
                or record_every < 1:
            raise ValueError(f"{self.name}: record_every must be a whole number >= 1, got "
                             f"{record_every!r}")
        return int(n_steps), int(record_every)

    def _joints(self, theta, omega) -> JointCoordinates:
        """Joint coordinates of the closed mechanism at (theta, omega), flattened to
        ``(size,)`` and ``(size, n_cylinders)`` (docs/models.md q mapping)."""
        theta, omega = np.broadcast_arrays(np.asarray(theta, float), np.asarray(omega, float))
        return joint_coordinates(self.engine, theta.reshape(-1), omega.reshape(-1))

    def _law_inputs(self, law: ForceLaw, t: float, theta: float, omega: float):
        """``(crank_torque, piston_forces)`` of ``law`` at one state, checked.

        Raises
        ------
        ReferenceError
            Piston forces of the wrong shape, or a non-finite input.
        """
        n = self.engine.n_cylinders
        forces = law.piston_forces(t, theta, omega)
        if type(forces) is not np.ndarray or forces.dtype != np.float64:
            forces = np.asarray(forces, float)
        torque = float(law.crank_torque(t, theta, omega))
        if forces.shape != (n,):
            raise ReferenceError(f"{self.name}: the force law returned piston forces of shape "
                                 f"{forces.shape}, expected ({n},)")
        if not (math.isfinite(torque) and all(map(math.isfinite, forces.tolist()))):
            raise ReferenceError(f"{self.name}: the force law returned non-finite inputs at "
                                 f"t = {t!r}, theta = {theta!r}: crank torque {torque!r}, "
                                 f"piston forces {forces!r}")
        return torque, forces

    def _to_cylinder(self, world: np.ndarray) -> np.ndarray:
        """World (x, y) vectors of each cylinder, shape (..., n_cylinders, 2), in the
        cylinder frames (rotated by ``-bank_i`` about z)."""
        a = self.engine.arrays
        cb, sb = a.cos_bank, a.sin_bank
        x, y = world[..., 0], world[..., 1]
        return np.stack([cb * x + sb * y, -sb * x + cb * y], axis=-1)

    @abc.abstractmethod
    def state(self, theta, omega) -> tuple[np.ndarray, np.ndarray]:
        """The simulator's joint positions and velocities at (theta, omega), broadcast
        together and flattened: shapes (n, nq) and (n, nv) (docs/models.md q mapping)."""

    @abc.abstractmethod
    def loop_gaps(self, q, v=None) -> tuple[np.ndarray, np.ndarray | None]:
        """Distance (m) and, when ``v`` is given, relative speed (m/s) of the two ends of
        every loop at one joint state, each shape (n_cylinders,) (None without ``v``)."""

    @abc.abstractmethod
    def crank_acceleration(self, theta, omega, crank_torque, piston_forces) -> np.ndarray:
        """Crank acceleration at consistent states built from (theta, omega), rad/s^2.

        Arguments broadcast as in :func:`fpem.crank_acceleration`."""

    @abc.abstractmethod
    def joint_reactions(self, theta, omega, crank_torque, piston_forces) -> ReferenceReactions:
        """Joint reactions at consistent states, as :func:`fpem.joint_reactions`."""

    @abc.abstractmethod
    def simulate(self, law: ForceLaw, theta0: float, omega0: float, t_end: float,
                 dt: float = 1e-5, record_every: int = 1) -> Trajectory:
        """Integrate from (theta0, omega0) for ``t_end`` seconds with the force law
        evaluated at every integration stage.

        ``t_end`` must be a whole number of steps ``dt`` and ``record_every`` a whole number
        >= 1; every reference checks its arguments alike (:meth:`_run_length`)."""
