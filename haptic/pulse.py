"""The spine in its pulse configuration (``pulse_loop``): the paper's square F_in pulses into the
reference model, no hand, no slave. ``haptic pulses`` (``haptic.experiments.pulses``), ``haptic run``
(``haptic.drivers.cli``) and ``haptic bench`` build their loops with it."""

from __future__ import annotations

import math

from controllers import CompensatorParams, PDParams
from haptic.inputs import SquareWave
from haptic.loop import ControlLoop, ForceLaw
from haptic.params import REFERENCE_AXES, REFERENCE_TRANSLATION, ReferenceModelParams

__all__ = ["pulse_loop"]


def pulse_loop(master, amplitude_n: float, *, compensator: CompensatorParams | None,
               reference: ReferenceModelParams = REFERENCE_TRANSLATION, period_s: float = 2.0,
               axis: int = 0, rig=None) -> ControlLoop:
    """The spine in its pulse configuration: F_ext a square wave on ``axis``, no hand, no slave.

    With a compensator the law is ``pd_sm`` with zero PD gains (``F_in = F_ext``, ``F_sys = F_in +
    F_comp``, the motors apply F_sys since no hand does); without, ``pd`` with zero gains
    (``F_sys = F_in``: the friction is left in). The reference model runs in both, so the error
    against it is measured either way. ``rig`` (``haptic.rig.RigParams``) puts the realism model
    between the master and the law (the run's own master: the encoder and latency the law meets).
    """
    comp = compensator if compensator is not None else CompensatorParams()
    ref = tuple(reference if i == axis else REFERENCE_AXES[i] for i in range(6))
    law = ForceLaw("pd_sm" if compensator is not None else "pd", (PDParams(kp=0.0),) * 6, (comp,) * 6, ref,
                   master.dt_s, axes=(axis,))
    stage = None
    if rig is not None and not rig.ideal:
        from haptic.rig import RigStage

        stage = RigStage(rig, master.dt_s, getattr(master, "motor_limit", [math.inf] * 6))
    return ControlLoop(master, law, input_force=SquareWave(amplitude_n, period_s, master.dt_s, axis=axis), rig=stage)
