"""A single-link pendulum driven by a joint torque: one coordinate (the textbook plant
of RBF-network sliding mode control examples)::

    m l^2 theta'' = -m g l sin(theta) - b theta' + tau.
"""

from __future__ import annotations

import math

import numpy as np

from omnirobot.plant.base import PhysicalParams, Plant
from omnirobot.registry import PlantSpec
from omnirobot.schema import setting


class PendulumParams(PhysicalParams):
    """Parameters of the pendulum."""

    m: float = setting(1.0, doc="Mass at the tip.", unit="kg", allowed="> 0", gt=0)
    l: float = setting(0.5, doc="Length.", unit="m", allowed="> 0", gt=0)  # noqa: E741
    b: float = setting(0.1, doc="Viscous joint friction.", unit="N m s/rad", allowed=">= 0", ge=0)
    g: float = setting(9.81, doc="Gravity.", unit="m/s^2", allowed=">= 0", ge=0)


def drift(q, dq, p, out):
    """``out <- -(g/l) sin(theta) - b/(m l^2) theta'``; ``p = (g/l, b/(m l^2), 1/(m l^2))``."""
    out[0] = -p[0] * math.sin(q[0]) - p[1] * dq[0]


def accel(q, dq, u, p, out):
    drift(q, dq, p, out)
    out[0] = out[0] + p[2] * u[0]


def solve_input(q, a, p, u):
    u[0] = a[0] / p[2]


class Pendulum(Plant):
    """The pendulum (module docstring)."""

    Params = PendulumParams

    def pack(self, params: PendulumParams) -> np.ndarray:
        ml2 = params.m * params.l * params.l
        return np.array([params.g / params.l, params.b / ml2, 1.0 / ml2])


Pendulum.spec = SPEC = PlantSpec(
    name="pendulum",
    cls=Pendulum,
    config=PendulumParams,
    n=1,
    m=1,
    accel=accel,
    drift=drift,
    solve_input=solve_input,
    coordinate_names=("theta",),
    coordinate_units=("rad",),
    input_names=("tau",),
    input_unit="N m",
    description="single-link pendulum, one coordinate (example plug-in)",
)
