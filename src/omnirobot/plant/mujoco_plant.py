"""The MuJoCo plant, registered as ``"mujoco"``: an omni or mecanum robot with real
wheels, rollers and contacts, stepped by MuJoCo in the project's sampled-data loop
(docs/mujoco.md §3).

The robot is the MJCF of :func:`omnirobot.plant.mujoco_model.robot_mjcf` (from the
``[robot]`` table) or a user's file with a mapping (``[plant.mujoco]``: ``mjcf``,
``wheel_joints``, ``actuators``, ``base``, ``command``; docs/mujoco.md §4).  The
registered ``accel``, ``drift`` and ``solve_input`` are those of the wheel-table model
of the same ``[robot]`` table (docs/model.md §12): what eq. (1) predicts for this robot,
and the controller's nominal model (``PlantSpec.nominal = "omni"``).  The motion itself
comes from :func:`stepper`: a :class:`Session` whose :meth:`Session.period` is step 5 of
the loop (docs/conventions.md §3): the input held over the period, ``dt / timestep``
MuJoCo steps, then the measured state, the base's pose ``(x, y, phi)`` with ``phi``
unwrapped and its velocity, written back into the loop's ``q, dq``.

MuJoCo is imported when a model is compiled, not when this module is (the registry
imports every plant module; ``omnirobot`` works without the ``mujoco`` extra).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from omnirobot.plant import wheeled as _wheeled
from omnirobot.plant.base import ParameterChange, Plant
from omnirobot.plant.disturbances import Disturbance, disturbance_at, is_builtin
from omnirobot.plant.mujoco_model import MjcfInfo, MujocoOptions, robot_mjcf
from omnirobot.plant.omni import RobotParams
from omnirobot.plant.wheeled import wheel_model
from omnirobot.registry import PlantSpec, register
from omnirobot.schema import AXES, POSE_UNITS

__all__ = ["MujocoRobot", "Session", "mujoco_available", "mujoco_version", "stepper"]

_INSTALL = "pip install 'omnirobot[mujoco]'"


def mujoco_available() -> bool:
    """Whether the ``mujoco`` package imports."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


#: the last warning MuJoCo reported in this process (see :func:`_mujoco`)
_LAST_WARNING: list[str] = []


def _record_warning(text: str) -> None:
    _LAST_WARNING[:] = [" ".join(str(text).split())]


def _mujoco():
    """The ``mujoco`` module; on first use its warnings are routed to
    :data:`_LAST_WARNING` (the plant reports them with a divergence) instead of MuJoCo's
    default, a file ``MUJOCO_LOG.TXT`` in the working directory, unless the process has
    set its own handler."""
    try:
        import mujoco
    except ImportError:
        raise ValueError(f"plant.type: 'mujoco' needs the MuJoCo package ({_INSTALL})") from None
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_record_warning)
    return mujoco


def mujoco_version() -> str | None:
    """The installed MuJoCo's version (``None`` if it is not installed)."""
    try:
        import mujoco
    except ImportError:
        return None
    return str(mujoco.__version__)


def yaw_of(quat: np.ndarray) -> float:
    """The heading (rad, in ``(-pi, pi]``) of the unit quaternion ``(w, x, y, z)``: the
    angle of the body's x axis projected on the floor."""
    w, x, y, z = (float(v) for v in quat)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class MujocoRobot(Plant):
    """An omni or mecanum robot simulated by MuJoCo (module docstring).

    Parameters
    ----------
    params : RobotParams, optional
        The robot (platform, masses, inertias, r, c, k); the generated model is built
        from it, and it is what a user's model is compared with.
    disturbance, changes, u_max
        As for :class:`~omnirobot.plant.base.Plant`.  The disturbance ``D_f`` (an
        acceleration of eq. (1)) is applied as the base wrench that gives eq. (1) that
        acceleration, ``T Mbar T^T D_f`` (docs/mujoco.md §3); changes set the base's
        mass and yaw inertia, the wheels' damping, armature and gear of the generated
        model at the change time.
    motor : Motor, optional
        DC gear-motors on the wheels (docs/motors.md): the generated model then has the
        motor's torque parameters (``Motor.torque_params``: wheel damping ``b``, inertia
        ``Iw + N^2 Jr``, actuator gear 1) and every physics step applies the motor
        torque of the held voltage at the wheel joint's speed (docs/mujoco.md §3);
        ``None``: the paper's actuator, ``k u``.
    options : MujocoOptions, optional
        ``[plant.mujoco]`` (docs/mujoco.md §2).
    """

    Params = RobotParams

    def __init__(
        self,
        params: RobotParams | None = None,
        disturbance: Disturbance | None = None,
        changes: Sequence[ParameterChange] = (),
        u_max: float | None = None,
        motor: Any = None,
        options: MujocoOptions | None = None,
    ) -> None:
        super().__init__(params, disturbance, changes, u_max, motor)
        self.options = options if options is not None else MujocoOptions()
        if motor is not None and self.options.mjcf is not None and self.options.command != "torque":
            raise ValueError(
                "plant.mujoco.command: a motor (plant.motor) gives the wheel torques; a user "
                "model with a motor needs command = 'torque'"
            )
        if not isinstance(self.options, MujocoOptions):
            raise ValueError(
                f"MujocoRobot.options: must be MujocoOptions, got {type(self.options).__name__}"
            )
        self._m = self.params.n_wheels
        for i, ch in enumerate(self.changes):
            p = ch.params
            if p.platform != self.params.platform or p.n_wheels != self._m:
                raise ValueError(
                    f"plant.changes[{i}]: must keep the platform {self.params.platform!r}"
                )
            if self.options.mjcf is not None:
                raise ValueError(
                    f"plant.changes[{i}]: parameter changes need the generated model (a user's "
                    "model, plant.mujoco.mjcf, has its own masses)"
                )
            for name in ("r", "L", "half_length", "half_width", "tau_c"):
                if getattr(p, name) != getattr(self.params, name):
                    raise ValueError(
                        f"plant.changes[{i}].{name}: the mujoco plant changes masses, inertias, "
                        "c and k during a run, not its geometry or tau_c"
                    )
        for where, p in [("robot", self.params)] + [
            (f"plant.changes[{i}]", ch.params) for i, ch in enumerate(self.changes)
        ]:
            if p.tau_c != 0.0:
                raise ValueError(
                    f"{where}.tau_c: the mujoco plant has no Coulomb friction model of the "
                    f"wheels (docs/mujoco.md §2), got {p.tau_c!r}"
                )
        if not is_builtin(self.disturbance):
            raise ValueError(
                f"plant.disturbance: the mujoco plant takes the built-in disturbances, not "
                f"{type(self.disturbance).__name__}"
            )
        self._xml: str | None = None
        self._info: MjcfInfo | None = None
        self._model = None
        if self.options.mjcf is not None:
            path = Path(self.options.mjcf)
            if not path.is_file():
                raise ValueError(f"plant.mujoco.mjcf: no such file: {self.options.mjcf}")

    # pickling (worker processes): the compiled model is rebuilt where it is used
    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_model"] = None
        return state

    @classmethod
    def from_config(cls, params: RobotParams, **options: Any) -> MujocoRobot:
        return cls(params, **options)

    @property
    def m(self) -> int:
        return self._m

    @property
    def n_inputs(self) -> int:  # type: ignore[override]
        return self._m

    @property
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(f"u{i + 1}" for i in range(self._m))

    def pack(self, params: RobotParams) -> np.ndarray:
        """The wheel-table model's vector (docs/model.md §12): the analytic model."""
        return _wheeled.WheeledRobot(params).pack(params)

    def physical(self, params: RobotParams) -> RobotParams:
        """The parameters of the simulated mechanics: ``params``, or with a motor its
        torque parameters (``k = 1``, ``c = b``, ``Iw + N^2 Jr``; docs/motors.md)."""
        return params if self.motor is None else self.motor.torque_params(params)

    def check_step(self, dt: float, substeps: int) -> None:
        """``ValueError`` naming the field unless ``dt`` is a whole number of MuJoCo
        timesteps and ``substeps`` is 1 (the physics steps at ``plant.mujoco.timestep``)."""
        if int(substeps) != 1:
            raise ValueError(
                "simulation.substeps: the mujoco plant steps at plant.mujoco.timestep; "
                f"substeps must be 1, got {substeps}"
            )
        h = self.options.timestep
        ratio = dt / h
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ValueError(
                f"plant.mujoco.timestep: must divide simulation.dt = {dt:g} s into a whole "
                f"number of steps, got {h:g} s"
            )

    def steps_per_period(self, dt: float) -> int:
        return int(round(dt / self.options.timestep))

    # the model
    def mjcf(self) -> str:
        """The MJCF text the plant runs (generated, or the user's file)."""
        if self._xml is None:
            if self.options.mjcf is None:
                self._xml, self._info = robot_mjcf(self.physical(self.params), self.options)
            else:
                self._xml = Path(self.options.mjcf).read_text()
        return self._xml

    def info(self) -> MjcfInfo | None:
        """What the generator computed (``None`` for a user's model)."""
        self.mjcf()
        return self._info

    def mjcf_sha256(self) -> str:
        return hashlib.sha256(self.mjcf().encode()).hexdigest()

    def model(self):
        """The compiled ``mujoco.MjModel`` (compiled once per plant object; its
        timestep set to ``plant.mujoco.timestep``).  ``ValueError`` naming
        ``plant.mujoco.mjcf`` when the file does not compile."""
        if self._model is None:
            mj = _mujoco()
            try:
                if self.options.mjcf is None:
                    model = mj.MjModel.from_xml_string(self.mjcf())
                else:
                    model = mj.MjModel.from_xml_path(str(self.options.mjcf))
            except ValueError as exc:
                text = " ".join(str(exc).split())
                raise ValueError(
                    f"plant.mujoco.mjcf: MuJoCo cannot load the model: {text}"
                ) from None
            model.opt.timestep = self.options.timestep
            self._mapping = _mapping(mj, model, self.options, self._m, self.params.platform)
            self._model = model
        return self._model

    def mapping(self) -> dict:
        """The resolved mapping: base body id, wheel joints' qpos/dof addresses,
        actuator ids."""
        self.model()
        return self._mapping

    def describe(self) -> dict:
        """As :meth:`Plant.describe`, with the options, MuJoCo's version and the hash of
        the MJCF the run used (docs/mujoco.md §3)."""
        out = super().describe()
        out["mujoco"] = {
            "version": mujoco_version(),
            "mjcf_sha256": self.mjcf_sha256(),
            "options": self.options.model_dump(mode="json"),
        }
        return out


def _mapping(mj, model, options: MujocoOptions, m: int, platform: str) -> dict:
    """Check the mapping of ``options`` against ``model``; one-line ``ValueError``s
    naming the field (docs/mujoco.md §4)."""
    generated = options.mjcf is None
    joints = [f"wheel{i + 1}" for i in range(m)] if generated else list(options.wheel_joints)
    if len(joints) != m:
        raise ValueError(
            f"plant.mujoco.wheel_joints: the controller's model (robot.platform = {platform!r}) "
            f"has {m} wheels, the mapping names {len(joints)} joints"
        )
    base_name = options.base if options.base is not None else ("base" if generated else None)
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mj.mjtJoint.mjJNT_FREE]
    if base_name is None:
        bodies = sorted({int(model.jnt_bodyid[j]) for j in free})
        if len(bodies) != 1:
            raise ValueError(
                "plant.mujoco.base: the model has "
                f"{len(bodies)} bodies with a free joint; name the robot's base"
            )
        base = bodies[0]
    else:
        base = mj.mj_name2id(model, mj.mjtObj.mjOBJ_BODY, base_name)
        if base < 0:
            raise ValueError(f"plant.mujoco.base: the model has no body {base_name!r}")
    base_free = [j for j in free if model.jnt_bodyid[j] == base]
    if not base_free:
        raise ValueError(
            f"plant.mujoco.base: body {mj.mj_id2name(model, mj.mjtObj.mjOBJ_BODY, base)!r} has "
            "no free joint"
        )
    jfree = base_free[0]
    qadr, vadr = [], []
    for name in joints:
        j = mj.mj_name2id(model, mj.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise ValueError(f"plant.mujoco.wheel_joints: the model has no joint {name!r}")
        if model.jnt_type[j] != mj.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"plant.mujoco.wheel_joints: joint {name!r} is not a hinge")
        qadr.append(int(model.jnt_qposadr[j]))
        vadr.append(int(model.jnt_dofadr[j]))
    if generated:
        acts = [f"motor{i + 1}" for i in range(m)]
    else:
        acts = list(options.actuators)
    act_ids = []
    for name in acts:
        a = mj.mj_name2id(model, mj.mjtObj.mjOBJ_ACTUATOR, name)
        if a < 0:
            raise ValueError(f"plant.mujoco.actuators: the model has no actuator {name!r}")
        act_ids.append(int(a))
    return {
        "base": int(base),
        "free_qpos": int(model.jnt_qposadr[jfree]),
        "free_dof": int(model.jnt_dofadr[jfree]),
        "wheel_qpos": np.array(qadr, dtype=int),
        "wheel_dof": np.array(vadr, dtype=int),
        "actuators": np.array(act_ids, dtype=int),
        "ctrl": generated or options.command == "ctrl",
    }


class Session:
    """One run of a :class:`MujocoRobot`: its ``MjData``, settled, and the loop's step 5
    (:meth:`period`).  Records the wheel joints' speeds at every ``t_k``
    (:attr:`wheel_speed`) and the ground speed of each wheel's contact (slip,
    docs/mujoco.md §5)."""

    def __init__(self, plant: MujocoRobot, q0, qd0, dt: float, rows: int,
                 sensing: str = "ideal", x_offset: int = 0) -> None:  # fmt: skip
        mj = _mujoco()
        self.mj = mj
        self.plant = plant
        base_model = plant.model()
        # a private copy: parameter changes write into it
        self.model = base_model.__copy__() if plant.changes else base_model
        self.data = mj.MjData(self.model)
        self.map = plant.mapping()
        self.steps = plant.steps_per_period(dt)
        self.dt = float(dt)
        self.sensing = sensing
        self.x_offset = int(x_offset)
        m = plant.m
        self.wheel_speed = np.zeros((rows, m))
        self.bad_steps = 0
        #: called as ``on_period(k + 1, session)`` after each period (e.g. a renderer)
        self.on_period = None
        #: why the run failed, if MuJoCo reported an unstable step (the divergence message)
        self.failure: str | None = None
        self._params = [
            plant.physical(p) for p in [plant.params] + [ch.params for ch in plant.changes]
        ]
        self._k_gain = float(self._params[0].k)
        motor = plant.motor
        self._motor = None if motor is None else motor.vector()
        self._inductive = motor is not None and motor.inductive
        self._current_i = np.zeros(m)  # armature currents (L > 0)
        self._energy = 0.0
        self._change_t = np.array([ch.t for ch in plant.changes], dtype=float)
        self._current = 0
        self._dvec = np.zeros(3)
        self._wrench = self._wrench_matrix(self._params[0])
        self._settle(np.asarray(q0, dtype=float), np.asarray(qd0, dtype=float))
        self._phi = float(q0[2])
        self._theta0 = self.data.qpos[self.map["wheel_qpos"]].copy()
        self._record(0)

    @staticmethod
    def _wrench_matrix(params: RobotParams) -> np.ndarray:
        return wheel_model(params).Mbar

    def _settle(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        mj, model, data = self.mj, self.model, self.data
        mp = self.map
        fa, fd = mp["free_qpos"], mp["free_dof"]
        mj.mj_resetData(model, data)
        z0 = float(data.qpos[fa + 2])
        n_settle = int(round(self.plant.options.settle / model.opt.timestep))
        for _ in range(n_settle):
            mj.mj_step(model, data)
        # the start pose: x, y, phi of q0 at the settled height, the settled tilt dropped
        z = float(data.qpos[fa + 2]) if n_settle else z0
        data.qpos[fa : fa + 3] = (q0[0], q0[1], z)
        half = 0.5 * q0[2]
        data.qpos[fa + 3 : fa + 7] = (math.cos(half), 0.0, 0.0, math.sin(half))
        data.qvel[:] = 0.0
        data.qvel[fd : fd + 2] = qd0[:2]
        data.qvel[fd + 5] = qd0[2]
        if np.any(qd0 != 0.0):
            # the wheels turn at the rolling speeds of the start velocity (docs/model.md §12)
            w = self.plant.wheel_speeds(q0, qd0)
            data.qvel[mp["wheel_dof"]] = w
        data.ctrl[:] = 0.0
        data.qfrc_applied[:] = 0.0
        data.xfrc_applied[:] = 0.0
        data.time = 0.0
        mj.mj_forward(model, data)

    def state(self, q: np.ndarray, dq: np.ndarray) -> None:
        """``q, dq <- `` the base's ``(x, y, phi)`` (``phi`` unwrapped) and velocity."""
        data, mp = self.data, self.map
        fa, fd = mp["free_qpos"], mp["free_dof"]
        yaw = yaw_of(data.qpos[fa + 3 : fa + 7])
        step = yaw - self._phi
        step -= 2.0 * math.pi * math.floor((step + math.pi) / (2.0 * math.pi))
        self._phi = self._phi + step
        q[0] = data.qpos[fa]
        q[1] = data.qpos[fa + 1]
        q[2] = self._phi
        dq[0] = data.qvel[fd]
        dq[1] = data.qvel[fd + 1]
        # the free joint's angular velocity is in the body frame: its world z component
        R = data.xmat[mp["base"]].reshape(3, 3)
        dq[2] = float(R[2] @ data.qvel[fd + 3 : fd + 6])

    def _record(self, row: int) -> None:
        if row < self.wheel_speed.shape[0]:
            self.wheel_speed[row] = self.data.qvel[self.map["wheel_dof"]]

    def _apply_params(self, idx: int) -> None:
        """The parameters of change ``idx`` into the generated model."""
        new, old = self._params[idx], self._params[self._current]
        model, info = self.model, self.plant.info()
        base = self.map["base"]
        model.body_mass[base] += new.M - old.M
        model.body_inertia[base][2] += new.Iv - old.Iv
        model.body_inertia[base][0] = model.body_inertia[base][1] = (
            0.5 * model.body_inertia[base][2]
        )
        for i, dof in enumerate(self.map["wheel_dof"]):
            model.dof_damping[dof] = new.c
            model.dof_armature[dof] = new.Iw - info.wheel_axle_inertia
            model.actuator_gear[self.map["actuators"][i]][0] = new.k
        self.mj.mj_setConst(model, self.data)
        self._k_gain = float(new.k)
        self._wrench = self._wrench_matrix(new)
        self._current = idx

    def _motor_torque(self, u, hstep: float) -> np.ndarray:
        """The motor torques of the held voltages ``u`` at the wheel joints' present
        speeds (docs/motors.md §1), the currents advanced over one physics step
        (``L > 0``: exactly, for the speed held over the step) and the energy drawn."""
        R, Lm, keN, ktN, tau_c, w_c, i_max, has_imax = self._motor
        w = self.data.qvel[self.map["wheel_dof"]]
        v = np.array(u, dtype=float)
        if has_imax != 0.0:
            v = np.clip(v, keN * w - R * i_max, keN * w + R * i_max)
        i_ss = (v - keN * w) / R
        if self._inductive:
            decay = math.exp(-R * hstep / Lm)
            i = i_ss + (self._current_i - i_ss) * decay
            self._current_i = i
        else:
            i = i_ss
        self._energy += hstep * float(np.dot(v, i))
        return ktN * i - tau_c * np.tanh(w / w_c)

    def period(self, tk, k, h, substeps, q, dq, x, u, p, dist, dkind, dpar, drand, dridx,
               dsum, d, *work):  # fmt: skip
        """Step 5 of the loop (docs/conventions.md §3) in MuJoCo: ``u`` held over
        ``[t_k, t_k + dt)``, ``dt / timestep`` steps; the disturbance evaluated at the
        start of every step; then ``q, dq`` the measured base state (and, with encoders,
        ``x`` the wheel angles since ``t_0``).  A step MuJoCo reports as unstable makes
        ``q`` NaN, which the loop's divergence check turns into ``SimulationDiverged``."""
        mj, model, data, mp = self.mj, self.model, self.data, self.map
        if self._change_t.shape[0]:
            idx = 0
            tc = tk + 1e-9 * self.dt
            for j in range(self._change_t.shape[0]):
                if self._change_t[j] <= tc:
                    idx = j + 1
            if idx != self._current:
                self._apply_params(idx)
        motor = self._motor is not None
        if not motor:
            if mp["ctrl"]:
                data.ctrl[mp["actuators"]] = u
            else:
                data.qfrc_applied[mp["wheel_dof"]] = self._k_gain * np.asarray(u)
        base = mp["base"]
        hstep = model.opt.timestep
        warn = data.warning[mj.mjtWarning.mjWARN_BADQACC].number
        for s in range(self.steps):
            if motor:  # the generated actuators have gear k = 1: ctrl is the torque
                tau = self._motor_torque(u, hstep)
                if mp["ctrl"]:
                    data.ctrl[mp["actuators"]] = tau
                else:
                    data.qfrc_applied[mp["wheel_dof"]] = tau
            if dist:
                disturbance_at(tk + s * hstep, k, dkind, dpar, drand, dridx, dsum, self._dvec)
                phi = yaw_of(data.xquat[base])
                c, sn = math.cos(phi), math.sin(phi)
                T = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
                w = T @ (self._wrench @ (T.T @ self._dvec))
                data.xfrc_applied[base, 0:2] = w[0:2]
                data.xfrc_applied[base, 5] = w[2]
            mj.mj_step(model, data)
        self.state(q, dq)
        if data.warning[mj.mjtWarning.mjWARN_BADQACC].number != warn:
            self.bad_steps += 1
            self.failure = "MuJoCo: " + (_LAST_WARNING[0] if _LAST_WARNING else "unstable step")
            q[0] = math.nan
        if motor:  # the motor's states (docs/motors.md §1): currents if L > 0, energy
            mm = self._current_i.shape[0]
            if self._inductive:
                for j in range(mm):
                    x[j] = self._current_i[j]
                x[mm] = self._energy
            else:
                x[0] = self._energy
        if self.sensing == "encoders":
            o = self.x_offset
            theta = data.qpos[mp["wheel_qpos"]] - self._theta0
            for j in range(theta.shape[0]):
                x[o + j] = theta[j]
        self._record(k + 1)
        if self.on_period is not None:
            self.on_period(k + 1, self)


def stepper(plant: MujocoRobot, q0, qd0, dt: float, rows: int, sensing: str = "ideal",
            x_offset: int = 0) -> Session:  # fmt: skip
    """The session of one run (``PlantSpec.stepper``, docs/mujoco.md §3)."""
    return Session(plant, q0, qd0, dt, rows, sensing, x_offset)


MujocoRobot.spec = SPEC = register(
    PlantSpec(
        name="mujoco",
        cls=MujocoRobot,
        config=RobotParams,
        n=3,
        m=3,
        accel=_wheeled.accel,
        drift=_wheeled.drift,
        solve_input=_wheeled.solve_input,
        coordinate_names=AXES,
        coordinate_units=POSE_UNITS,
        input_names=("u1", "u2", "u3"),
        input_unit="V",
        description="the robot table's robot with wheels, rollers and contacts in MuJoCo "
        "(docs/mujoco.md)",
        wheel_speeds=_wheeled.wheel_speeds,
        from_wheel_speeds=_wheeled.from_wheel_speeds,
        options=MujocoOptions,
        nominal="omni",
        stepper=stepper,
    )
)
