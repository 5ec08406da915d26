"""A planar hovercraft with four thrusters: ``n = 3`` coordinates (x, y, phi), ``m = 4``
inputs (thrusts, N), so the input allocation is not unique: omnirobot's rule is the
minimum-norm thrust.

Thruster ``i`` sits at distance ``arm`` from the centre on the body axes, at body
angle ``(i - 1) pi/2``, and pushes tangentially (counter-clockwise), so in the body
frame the force and torque of the thrusts ``u`` are ``B u`` with::

    B = [[0, -1,  0,  1],
         [1,  0, -1,  0],
         [a,  a,  a,  a]]          (a = arm),   B B^T = diag(2, 2, 4 a^2).

In the world frame, with ``R(phi)`` the rotation of the body and viscous drag::

    M (xdd, ydd) = R(phi) (B u)_xy - c_lin (xd, yd)
    I phidd      = (B u)_phi       - c_rot phid

so ``qddot = f(qdot) + G(phi) u`` with ``G = D Rt(phi) B``, ``D = diag(1/M, 1/M, 1/I)``,
``Rt = blockdiag(R, 1)``.  Because ``B B^T`` commutes with ``Rt``, the minimum-norm
solution of ``G u = a`` has the closed form ``u = B^T Rt^T (B B^T)^-1 D^-1 a``.
"""

from __future__ import annotations

import math

import numpy as np

from omnirobot.plant.base import PhysicalParams, Plant
from omnirobot.registry import PlantSpec
from omnirobot.schema import setting


class HovercraftParams(PhysicalParams):
    """Parameters of the hovercraft (the ``[robot]`` table with ``plant.type =
    "hovercraft"``)."""

    M: float = setting(4.0, doc="Mass.", unit="kg", allowed="> 0", gt=0)
    I: float = setting(0.12, doc="Yaw moment of inertia.", unit="kg m^2", allowed="> 0", gt=0)
    c_lin: float = setting(0.8, doc="Linear drag.", unit="N s/m", allowed=">= 0", ge=0)
    c_rot: float = setting(0.05, doc="Rotational drag.", unit="N m s/rad", allowed=">= 0", ge=0)
    arm: float = setting(0.2, doc="Lever arm of the thrusters.", unit="m", allowed="> 0", gt=0)


def accel(q, dq, u, p, out):
    """``out <- f(qdot) + G(phi) u``; ``p = (M, I, c_lin, c_rot, arm)``."""
    c = math.cos(q[2])
    s = math.sin(q[2])
    fx = u[3] - u[1]  # body force x
    fy = u[0] - u[2]  # body force y
    tau = p[4] * (((u[0] + u[1]) + u[2]) + u[3])
    out[0] = (c * fx - s * fy) / p[0] - p[2] / p[0] * dq[0]
    out[1] = (s * fx + c * fy) / p[0] - p[2] / p[0] * dq[1]
    out[2] = tau / p[1] - p[3] / p[1] * dq[2]


def drift(q, dq, p, out):
    """``out <- f(qdot)`` (drag)."""
    out[0] = -p[2] / p[0] * dq[0]
    out[1] = -p[2] / p[0] * dq[1]
    out[2] = -p[3] / p[1] * dq[2]


def solve_input(q, a, p, u):
    """``u <- B^T Rt(phi)^T (B B^T)^-1 D^-1 a``: the minimum-norm thrusts with ``G u = a``."""
    c = math.cos(q[2])
    s = math.sin(q[2])
    wx = p[0] * a[0]
    wy = p[0] * a[1]
    vx = 0.5 * (c * wx + s * wy)
    vy = 0.5 * (-s * wx + c * wy)
    vphi = p[1] * a[2] / (4.0 * p[4] * p[4])
    u[0] = vy + p[4] * vphi
    u[1] = -vx + p[4] * vphi
    u[2] = -vy + p[4] * vphi
    u[3] = vx + p[4] * vphi


class Hovercraft(Plant):
    """The four-thruster hovercraft (module docstring)."""

    Params = HovercraftParams

    def pack(self, params: HovercraftParams) -> np.ndarray:
        return np.array([params.M, params.I, params.c_lin, params.c_rot, params.arm])


Hovercraft.spec = SPEC = PlantSpec(
    name="hovercraft",
    cls=Hovercraft,
    config=HovercraftParams,
    n=3,
    m=4,
    accel=accel,
    drift=drift,
    solve_input=solve_input,
    coordinate_names=("x", "y", "phi"),
    coordinate_units=("m", "m", "rad"),
    input_names=("f1", "f2", "f3", "f4"),
    input_unit="N",
    description="planar hovercraft with four thrusters, m = 4 > n = 3 (example plug-in)",
)
