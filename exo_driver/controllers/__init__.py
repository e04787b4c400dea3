"""Position controllers behind one small interface: `reset()` and `step(setpoint, measurement, dt)`."""

from exo_driver.controllers.base import Controller
from exo_driver.controllers.channel_model import ChannelModel
from exo_driver.controllers.hybrid import HybridController, HybridGains
from exo_driver.controllers.mrac import MRAC_EXPERIMENT_GAINS, MRAC_SIMULATION_GAINS, MRACController, MRACGains
from exo_driver.controllers.pi import PIController

__all__ = [
    "MRAC_EXPERIMENT_GAINS",
    "MRAC_SIMULATION_GAINS",
    "ChannelModel",
    "Controller",
    "HybridController",
    "HybridGains",
    "MRACController",
    "MRACGains",
    "PIController",
]
