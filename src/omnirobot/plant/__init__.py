"""Plant models (the registered omni robot, the plant interface), references and
disturbances."""

from omnirobot.plant.base import ParameterChange, PhysicalParams, Plant, SecondOrderPlant
from omnirobot.plant.omni import OmniRobot, RobotParams

__all__ = ["OmniRobot", "ParameterChange", "PhysicalParams", "Plant", "RobotParams",
           "SecondOrderPlant"]  # fmt: skip
