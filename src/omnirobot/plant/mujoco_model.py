"""The MJCF model of an omni or mecanum robot for MuJoCo, generated from the same
``[robot]`` table as the analytic models (docs/mujoco.md §1), and the ``[plant.mujoco]``
options table (docs/mujoco.md §2).

The robot: a base body on a free joint, one wheel body per row of the platform's wheel
table (docs/model.md §12) on a hinge along its axle, each wheel carrying ``rollers``
passive rollers on free hinges.  Every roller is an ellipsoid whose long axis is the
roller axis (the wheel-table roller angle: 90 deg omni, 45 deg mecanum); its semi-axes
are chosen so that the wheel's contact radius is ``r`` to fourth order in the roller's
phase (docs/mujoco.md §1.2).  The masses and inertias are split so that the robot has
the table's total mass ``M``, yaw inertia ``Iv`` (wheels included, as eq. (1) counts
them) and wheel inertia ``Iw`` about each axle (the wheel's own inertia plus the joint
``armature``, the reflected inertia of a gear-motor).  Wheel joints have the viscous
damping ``c``; the paper's actuator is a ``motor`` actuator of gear ``k`` on each wheel
joint, so ``ctrl = u`` in volts gives the torque ``k u``.

This module does not import MuJoCo: it writes text (``omnirobot mjcf`` works without the
``mujoco`` extra).  :mod:`omnirobot.plant.mujoco_plant` compiles and runs it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import model_validator

from omnirobot.schema import Table, setting

__all__ = ["MjcfInfo", "MujocoOptions", "robot_mjcf", "roller_geometry"]

#: the floor's and the rollers' collision bits (docs/mujoco.md §1.3): rollers touch the
#: floor only, never each other, the base or the hubs
_ROLLER_CONTYPE = 1


class MujocoOptions(Table):
    """``[plant.mujoco]``: the MuJoCo plant's model and stepping options (docs/mujoco.md §2).

    The generated robot's fields apply when ``mjcf`` is unset; ``mjcf`` with
    ``wheel_joints`` (and optionally ``actuators``, ``base``, ``command``) runs a user
    model instead (docs/mujoco.md §4).
    """

    timestep: float = setting(
        0.0005,
        doc="MuJoCo's timestep: the physics takes simulation.dt / timestep steps per control "
        "period (a whole number), the input held.",
        unit="s",
        allowed="> 0 and <= 0.01, dividing simulation.dt",
        gt=0,
        le=0.01,
    )
    settle: float = setting(
        0.3,
        doc="Time the robot stands with zero input before t = 0 so that the contacts reach "
        "their rest penetration; then the pose is set to simulation.q0 (height, wheel and "
        "roller angles kept).",
        unit="s",
        allowed=">= 0 and <= 5",
        ge=0,
        le=5,
    )
    rollers: int = setting(
        12,
        doc="Passive rollers per wheel (generated robot).",
        unit="1",
        allowed="6 .. 64",
        ge=6,
        le=64,
    )
    roller_fraction: float = setting(
        0.25,
        doc="Roller radius as a fraction of the wheel radius r (generated robot).",
        unit="1",
        allowed="0.1 .. 0.45",
        ge=0.1,
        le=0.45,
    )
    hub_mass: float = setting(
        0.05,
        doc="Mass of one wheel hub (generated robot; taken from the base so that the total "
        "is robot.M).",
        unit="kg",
        allowed="> 0",
        gt=0,
    )
    roller_mass: float = setting(
        0.004,
        doc="Mass of one roller (generated robot; taken from the base).",
        unit="kg",
        allowed="> 0",
        gt=0,
    )
    roller_damping: float = setting(
        1e-5,
        doc="Viscous friction of a roller's hinge (generated robot).",
        unit="N m s/rad",
        allowed=">= 0",
        ge=0,
    )
    roller_frictionloss: float = setting(
        0.0,
        doc="Dry friction torque of a roller's hinge (generated robot; a value above "
        "mu * normal force * roller radius locks the rollers, docs/mujoco.md §1.4).",
        unit="N m",
        allowed=">= 0",
        ge=0,
    )
    roller_armature: float = setting(
        1e-7,
        doc="Armature (added inertia) of a roller's hinge (generated robot).",
        unit="kg m^2",
        allowed=">= 0",
        ge=0,
    )
    friction: float = setting(
        1.0,
        doc="Sliding friction coefficient of the roller-floor contacts (generated robot).",
        unit="1",
        allowed="> 0 and <= 5",
        gt=0,
        le=5,
    )
    contact_timeconst: float = setting(
        0.005,
        doc="Time constant of the contacts' soft constraint (solref[0]; generated robot); "
        "must be at least 2 timesteps.",
        unit="s",
        allowed="> 0 and <= 0.1",
        gt=0,
        le=0.1,
    )
    contact_dampratio: float = setting(
        1.0,
        doc="Damping ratio of the contacts' soft constraint (solref[1]; generated robot).",
        unit="1",
        allowed="> 0 and <= 10",
        gt=0,
        le=10,
    )
    mjcf: str | None = setting(
        None,
        doc="A user's MJCF file to run instead of the generated robot (docs/mujoco.md §4); "
        "relative paths are taken from the working directory.",
        unit="path",
        allowed="an existing MJCF file, or none",
    )
    base: str | None = setting(
        None,
        doc="The body whose pose is the measured q = (x, y, phi) in the user's model; it "
        "needs a free joint. Unset: 'base' for the generated robot, else the only body "
        "with a free joint.",
        unit="body name",
        allowed="a body of the model with a free joint, or none",
    )
    wheel_joints: list[str] = setting(
        factory=list,
        doc="The wheel hinges of the user's model, in the order of the inputs u1..um "
        "(a positive speed moves the wheel centre along its rolling direction).",
        unit="joint names",
        allowed="as many hinge joints of the model as the platform has wheels",
    )
    actuators: list[str] = setting(
        factory=list,
        doc="With command = 'ctrl': the user's actuators in the order of the inputs "
        "(ctrl_i = u_i).",
        unit="actuator names",
        allowed="empty, or one actuator per wheel",
    )
    command: Literal["torque", "ctrl"] = setting(
        "torque",
        doc="Units of the command in the user's model: 'torque' applies k u_i (robot.k, "
        "N m) to wheel joint i; 'ctrl' writes u_i to actuator i's ctrl (the file's "
        "actuator then says what a unit of u means).",
        allowed="'torque', 'ctrl'",
    )

    @model_validator(mode="after")
    def _check_mapping(self) -> MujocoOptions:
        if self.contact_timeconst < 2.0 * self.timestep * (1.0 - 1e-9):
            raise ValueError(
                f"contact_timeconst: must be >= 2 timesteps = {2 * self.timestep:g} s (MuJoCo's "
                f"soft contacts are not resolved below that), got {self.contact_timeconst:g}"
            )
        if self.mjcf is None:
            for name in ("wheel_joints", "actuators"):
                if getattr(self, name):
                    raise ValueError(f"{name}: only with a user model (plant.mujoco.mjcf)")
            if self.command != "torque":
                raise ValueError("command: 'ctrl' only with a user model (plant.mujoco.mjcf)")
            return self
        if not Path(self.mjcf).is_file():
            raise ValueError(f"mjcf: no such file: {self.mjcf}")
        if not self.wheel_joints:
            raise ValueError(
                "wheel_joints: a user model (plant.mujoco.mjcf) needs its wheel joints in the "
                "order of the inputs"
            )
        if self.command == "ctrl" and len(self.actuators) != len(self.wheel_joints):
            raise ValueError(
                f"actuators: command = 'ctrl' needs one actuator per wheel joint "
                f"({len(self.wheel_joints)}), got {len(self.actuators)}"
            )
        if self.command == "torque" and self.actuators:
            raise ValueError("actuators: only with command = 'ctrl'")
        return self


@dataclass(frozen=True)
class MjcfInfo:
    """What the generator computed (docs/mujoco.md §1): the numbers a test checks
    against MuJoCo (``mj_fullM``, body masses) and the names the plant maps."""

    base_mass: float  # kg
    base_izz: float  # kg m^2, about the vertical axis through the centre
    wheel_mass: float  # kg, hub + rollers of one wheel
    wheel_axle_inertia: float  # kg m^2, hub and rollers (locked) about the axle
    armature: float  # kg m^2, Iw - wheel_axle_inertia
    rest_height: float  # m, height of the base origin (the axles) with the rollers on the floor
    roller_radius: float  # m, b
    roller_half_length: float  # m, the long semi-axis of the ellipsoid
    roller_centre_radius: float  # m, distance of a roller's centre from the axle
    wheel_joints: tuple[str, ...]
    actuators: tuple[str, ...]


def roller_geometry(r: float, fraction: float, gamma_deg: float) -> tuple[float, float, float]:
    """``(b, a, R_c)``: the roller radius, long semi-axis and centre radius of a wheel of
    radius ``r`` whose rollers' axes make the angle ``gamma`` with the axle
    (docs/mujoco.md §1.2).

    The support of an ellipsoid (semi-axes ``a`` along its axis ``e``, ``b`` across) at
    ``R_c = r - b`` from the axle, in the direction at wheel angle ``alpha``, is
    ``h = R_c cos(alpha) + sqrt(b^2 + (a^2 - b^2) cos^2(psi) sin^2(alpha))`` with ``psi =
    90 deg - gamma`` the tilt of ``e`` out of the wheel plane.  ``h(0) = r`` and
    ``h''(0) = 0`` give ``(a^2 - b^2) cos^2(psi) = b (r - b)``, so the contact radius is
    ``r + O(alpha^4)``.
    """
    b = fraction * r
    cpsi = math.sin(math.radians(abs(gamma_deg)))  # cos(90 - gamma) = sin(gamma)
    a = math.sqrt(b * b + b * (r - b) / (cpsi * cpsi))
    return b, a, r - b


def _rot_y(beta: float) -> np.ndarray:
    c, s = math.cos(beta), math.sin(beta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _frame_with_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector ``axis`` (columns x, y, z)."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def _vec(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in v)


def _quat(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of the rotation ``R``."""
    t = np.trace(R)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) * 2
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)


def robot_mjcf(params, options: MujocoOptions | None = None,
               timestep: float | None = None) -> tuple[str, MjcfInfo]:  # fmt: skip
    """The MJCF text of the robot of ``params`` (a ``RobotParams``: its platform's wheel
    table, ``M``, ``Iv``, ``Iw``, ``r``, ``c``, ``k``) and what was computed.

    ``timestep`` (default ``options.timestep``) is written into ``<option>``.  Raises
    ``ValueError`` naming the field when the parts do not fit: hubs and rollers heavier
    than ``M``, their inertias larger than ``Iv`` or ``Iw``.
    """
    opts = options if options is not None else MujocoOptions()
    h = opts.timestep if timestep is None else float(timestep)
    table = params.wheel_table()
    m = table.shape[0]
    r = float(params.r)
    N = int(opts.rollers)
    mr, mh = float(opts.roller_mass), float(opts.hub_mass)
    wheel_mass = mh + N * mr
    base_mass = float(params.M) - m * wheel_mass
    if base_mass <= 0.1 * float(params.M):
        raise ValueError(
            f"plant.mujoco.hub_mass: {m} wheels of {wheel_mass:g} kg (hub_mass + rollers x "
            f"roller_mass) leave less than 10 % of robot.M = {params.M:g} kg for the base"
        )
    # hub: a cylinder of radius 0.6 r and width 0.4 r along the axle (local y)
    rh, wh = 0.6 * r, 0.4 * r
    hub_axle = 0.5 * mh * rh * rh
    hub_perp = mh * (3 * rh * rh + wh * wh) / 12.0
    hub_I = np.diag([hub_perp, hub_axle, hub_perp])  # wheel frame: x = d, y = a, z = up
    lines_wheels = []
    wheel_axle_inertia = None
    izz_wheels = 0.0
    joints, acts = [], []
    for i, (x, y, direction, gamma) in enumerate(table):
        th = math.radians(direction)
        d = np.array([math.cos(th), math.sin(th), 0.0])
        a_ax = np.array([-math.sin(th), math.cos(th), 0.0])
        Rw = np.column_stack([d, a_ax, [0.0, 0.0, 1.0]])  # wheel frame in the base frame
        b, a_len, Rc = roller_geometry(r, opts.roller_fraction, gamma)
        g = math.radians(gamma)
        e0 = np.array([math.sin(g), math.cos(g), 0.0])  # roller axis at the bottom (wheel frame)
        I_roll = np.diag([mr * (b * b + a_len * a_len) / 5.0] * 2 + [2.0 * mr * b * b / 5.0])
        I_wheel = hub_I.copy()  # about the wheel centre, wheel frame
        rollers = []
        for j in range(N):
            beta = 2.0 * math.pi * j / N
            Ry = _rot_y(beta)
            pos = Ry @ np.array([0.0, 0.0, -Rc])
            Rr = _frame_with_z(Ry @ e0)
            I_c = Rr @ I_roll @ Rr.T
            I_wheel += I_c + mr * (pos @ pos * np.eye(3) - np.outer(pos, pos))
            rollers.append((pos, Rr))
        axle = float(I_wheel[1, 1])
        if wheel_axle_inertia is None:
            wheel_axle_inertia = axle
        # yaw inertia of the wheel assembly about the robot's vertical axis
        I_base = Rw @ I_wheel @ Rw.T
        izz_wheels += float(I_base[2, 2]) + wheel_mass * (x * x + y * y)
        armature = float(params.Iw) - axle
        if armature < 0:
            raise ValueError(
                f"robot.Iw: the hub and rollers alone have {axle:.4g} kg m^2 about the axle, "
                f"more than Iw = {params.Iw:g}; lower plant.mujoco.hub_mass or roller_mass"
            )
        wname = f"wheel{i + 1}"
        joints.append(wname)
        acts.append(f"motor{i + 1}")
        body = [
            f'    <body name="{wname}" pos="{_vec((x, y, 0.0))}" quat="{_vec(_quat(Rw))}">',
            f'      <joint name="{wname}" type="hinge" axis="0 1 0" damping="{params.c:.12g}" '
            f'armature="{armature:.12g}"/>',
            f'      <inertial pos="0 0 0" mass="{mh:.12g}" '
            f'diaginertia="{_vec((hub_perp, hub_axle, hub_perp))}"/>',
            f'      <geom class="visual" type="cylinder" size="{rh:.6g} {0.5 * wh:.6g}" '
            f'zaxis="0 1 0" rgba="0.3 0.3 0.35 1"/>',
        ]
        for j, (pos, Rr) in enumerate(rollers):
            rn = f"{wname}_roller{j + 1}"
            body += [
                f'      <body name="{rn}" pos="{_vec(pos)}" quat="{_vec(_quat(Rr))}">',
                f'        <joint name="{rn}" class="roller" type="hinge" axis="0 0 1"/>',
                f'        <inertial pos="0 0 0" mass="{mr:.12g}" '
                f'diaginertia="{_vec(np.diag(I_roll))}"/>',
                f'        <geom class="roller" type="ellipsoid" size="{_vec((b, b, a_len))}"/>',
                "      </body>",
            ]
        body.append("    </body>")
        lines_wheels += body
    base_izz = float(params.Iv) - izz_wheels
    if base_izz <= 0:
        raise ValueError(
            f"robot.Iv: the wheels alone have {izz_wheels:.4g} kg m^2 about the vertical "
            f"axis, more than Iv = {params.Iv:g}"
        )
    # the base's roll and pitch inertias (not in eq. (1)): those of a flat body with this
    # yaw inertia, Ixx = Iyy = Izz / 2 (the triangle inequality of a rigid body's inertia)
    rad = float(np.max(np.hypot(table[:, 0], table[:, 1])))
    ixx = 0.5 * base_izz
    rest = r  # the axles' height: the rollers' support at the bottom is exactly r
    gear = float(params.k)
    actuators = [
        f'    <motor name="motor{i + 1}" joint="wheel{i + 1}" gear="{gear:.12g}"/>'
        for i in range(m)
    ]
    xml = "\n".join(
        [
            f'<mujoco model="omnirobot-{params.platform}">',
            "  <!-- generated by omnirobot (docs/mujoco.md §1) from the [robot] table: "
            f"M={params.M:g} kg, Iv={params.Iv:g} kg m^2, Iw={params.Iw:g} kg m^2, "
            f"r={params.r:g} m, c={params.c:g} N m s/rad, k={params.k:g} N m/V -->",
            '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
            f'  <option timestep="{h:.12g}" integrator="implicitfast" gravity="0 0 -9.81"/>',
            "  <default>",
            f'    <geom solref="{opts.contact_timeconst:.12g} {opts.contact_dampratio:.12g}" '
            f'friction="{opts.friction:.12g} 0.005 0.0001" condim="3"/>',
            '    <default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>',
            f'    <default class="roller"><geom contype="{_ROLLER_CONTYPE}" conaffinity="0" '
            'rgba="0.9 0.5 0.1 1"/>',
            f'      <joint damping="{opts.roller_damping:.12g}" '
            f'frictionloss="{opts.roller_frictionloss:.12g}" '
            f'armature="{opts.roller_armature:.12g}"/>',
            "    </default>",
            "  </default>",
            "  <asset>",
            '    <texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" '
            'rgb2="0.75 0.75 0.75" width="512" height="512"/>',
            '    <material name="grid" texture="grid" texrepeat="40 40" reflectance="0"/>',
            "  </asset>",
            "  <worldbody>",
            '    <light pos="0 0 4" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>',
            f'    <geom name="floor" type="plane" size="20 20 0.1" material="grid" contype="0" '
            f'conaffinity="{_ROLLER_CONTYPE}"/>',
            f'    <body name="base" pos="0 0 {rest:.12g}">',
            '      <freejoint name="base"/>',
            f'      <inertial pos="0 0 0" mass="{base_mass:.12g}" '
            f'diaginertia="{_vec((ixx, ixx, base_izz))}"/>',
            f'      <geom class="visual" type="cylinder" size="{0.85 * rad:.6g} {0.3 * r:.6g}" '
            f'pos="0 0 {0.9 * r:.6g}" rgba="0.2 0.4 0.8 1"/>',
            f'      <geom class="visual" type="box" size="{0.2 * rad:.6g} {0.03 * rad:.6g} '
            f'{0.05 * r:.6g}" pos="{0.6 * rad:.6g} 0 {1.25 * r:.6g}" rgba="1 1 1 1"/>',
            *["  " + ln for ln in lines_wheels],
            "    </body>",
            "  </worldbody>",
            "  <actuator>",
            *actuators,
            "  </actuator>",
            "</mujoco>",
            "",
        ]
    )
    b, a_len, Rc = roller_geometry(r, opts.roller_fraction, float(table[0, 3]))
    info = MjcfInfo(
        base_mass=base_mass,
        base_izz=base_izz,
        wheel_mass=wheel_mass,
        wheel_axle_inertia=float(wheel_axle_inertia),
        armature=float(params.Iw) - float(wheel_axle_inertia),
        rest_height=rest,
        roller_radius=b,
        roller_half_length=a_len,
        roller_centre_radius=Rc,
        wheel_joints=tuple(joints),
        actuators=tuple(acts),
    )
    return xml, info
