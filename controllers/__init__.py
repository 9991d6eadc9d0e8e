"""Discrete-time controllers of the haptic master (numpy and the standard library only).

Everything here runs at the control period Ts (0.4 ms in the paper), keeps its state in arrays
allocated once, and exposes ``reset()`` and ``step()``.
"""

from controllers.filters import LowPass, zoh_first_order
from controllers.pd import PDForceController, PDParams
from controllers.reference_model import ReferenceModel, ReferenceModelParams, reference_model_coefficients
from controllers.sliding_mode import (
    COMPENSATOR_VARIANTS,
    SLIDING_WINDOW_STEPS,
    AxisModelFollowing,
    CompensatorParams,
    ModelFollowingCompensator,
    SlidingModeCompensator,
)
from controllers.velocity import EncoderVelocity, quantize

__all__ = [
    "AxisModelFollowing",
    "COMPENSATOR_VARIANTS",
    "CompensatorParams",
    "EncoderVelocity",
    "LowPass",
    "ModelFollowingCompensator",
    "PDForceController",
    "PDParams",
    "ReferenceModel",
    "ReferenceModelParams",
    "SLIDING_WINDOW_STEPS",
    "SlidingModeCompensator",
    "quantize",
    "reference_model_coefficients",
    "zoh_first_order",
]
