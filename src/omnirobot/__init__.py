"""omnirobot: trajectory-tracking control of omnidirectional mobile robots.

Simulate, compare and tune sliding mode (SMC), RBF-neural-network adaptive SMC and
computed-torque controllers on the three-wheeled omni robot of Pham, Le & Nguyen
(see ``docs/``), on four-wheeled omni and mecanum robots or any table of wheels
(:class:`WheeledRobot`), or on a plant of your own.
"""

from omnirobot._version import __version__
from omnirobot.control import (
    AdaptiveRBFSlidingModeController,
    ComputedTorqueController,
    Controller,
    SlidingModeController,
    SuperTwistingController,
)
from omnirobot.plant.base import ParameterChange, Plant, SecondOrderPlant
from omnirobot.plant.disturbances import (
    ConstantDisturbance,
    Disturbance,
    NoDisturbance,
    RandomDisturbance,
    SinusoidalDisturbance,
)
from omnirobot.plant.omni import OmniRobot, RobotParams
from omnirobot.plant.references import (
    CurveReference,
    Heading,
    Reference,
    SplineReference,
    StepReference,
    make_reference,
)
from omnirobot.plant.wheel_table import Wheel
from omnirobot.plant.wheeled import WheeledRobot
from omnirobot.sim.batch import (
    BatchResult,
    BatchRun,
    BatchValidationError,
    Scenario,
    simulate_batch,
)
from omnirobot.sim.result import MeasurementNoise, SimulationDiverged, SimulationResult
from omnirobot.sim.sensors import Encoder, Sensors, Tracker
from omnirobot.sim.simulator import simulate

__all__ = [
    "AdaptiveRBFSlidingModeController",
    "BatchResult",
    "BatchRun",
    "BatchValidationError",
    "ComputedTorqueController",
    "ConstantDisturbance",
    "Controller",
    "CurveReference",
    "Disturbance",
    "Encoder",
    "Heading",
    "MeasurementNoise",
    "NoDisturbance",
    "OmniRobot",
    "ParameterChange",
    "Plant",
    "RandomDisturbance",
    "Reference",
    "RobotParams",
    "Scenario",
    "SecondOrderPlant",
    "Sensors",
    "SimulationDiverged",
    "SimulationResult",
    "SinusoidalDisturbance",
    "SlidingModeController",
    "SuperTwistingController",
    "SplineReference",
    "StepReference",
    "Tracker",
    "Wheel",
    "WheeledRobot",
    "__version__",
    "make_reference",
    "simulate",
    "simulate_batch",
]
