"""Plant models (the registered omni robot and the wheel-table model of other platforms,
the plant interface), references and disturbances."""

from omnirobot.plant.base import ParameterChange, PhysicalParams, Plant, SecondOrderPlant
from omnirobot.plant.omni import OmniRobot, RobotParams
from omnirobot.plant.wheel_table import Wheel
from omnirobot.plant.wheeled import WheeledRobot

__all__ = ["OmniRobot", "ParameterChange", "PhysicalParams", "Plant", "RobotParams",
           "SecondOrderPlant", "Wheel", "WheeledRobot"]  # fmt: skip
