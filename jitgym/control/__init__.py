"""PX4-style control cascade and mixer."""

from jitgym.control.cascade import CascadeConfig, PX4Cascade, SetpointMode
from jitgym.control.mixer import Mixer

__all__ = ["CascadeConfig", "PX4Cascade", "SetpointMode", "Mixer"]
