"""Control laws, one registered module each (docs/extending.md): classical SMC
(``smc``), RBF-adaptive SMC (``asmc_rbf``), computed torque (``ctc``) and
super-twisting SMC (``super_twisting``), on the building blocks of ``base`` and
``sliding``."""

from omnirobot.control.asmc_rbf import AdaptiveRBFSlidingModeController, default_centres
from omnirobot.control.base import Controller
from omnirobot.control.ctc import ComputedTorqueController
from omnirobot.control.smc import SlidingModeController
from omnirobot.control.super_twisting import SuperTwistingController

__all__ = [
    "AdaptiveRBFSlidingModeController",
    "ComputedTorqueController",
    "Controller",
    "SlidingModeController",
    "SuperTwistingController",
    "default_centres",
]
