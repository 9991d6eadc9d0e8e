"""Discrete-time controllers of the haptic master (numpy and the standard library only).

Everything here runs at the control period Ts (0.4 ms in the paper) and keeps its state in arrays
allocated once. The force law of an axis (PD, compensator, motor command) is one function over
explicit state, ``controllers.law_kernel.law_step``; ``KernelLaw`` is an object around its rows.
"""

from controllers.filters import LowPass, zoh_first_order
from controllers.law import KernelLaw
from controllers.pd import PDParams
from controllers.reference_model import ReferenceModel, ReferenceModelParams, reference_model_coefficients
from controllers.sliding_mode import (
    COMPENSATOR_VARIANTS,
    SLIDING_WINDOW_STEPS,
    CompensatorParams,
)
from controllers.velocity import EncoderVelocity, quantize

__all__ = [
    "COMPENSATOR_VARIANTS",
    "CompensatorParams",
    "EncoderVelocity",
    "KernelLaw",
    "LowPass",
    "PDParams",
    "ReferenceModel",
    "ReferenceModelParams",
    "SLIDING_WINDOW_STEPS",
    "quantize",
    "reference_model_coefficients",
    "zoh_first_order",
]
