"""Simulated 6-DOF haptic master joystick with sliding-mode friction compensation.

Subpackages and modules: ``params`` (parameters with sources), ``friction`` (friction laws),
``plant`` (the paper's 1-DOF model), ``master`` (the MuJoCo master), ``experiments`` (pulses,
Table 1), ``drivers`` (device contract, safety layer, UDP), ``cli``.
"""

__version__ = "0.1.0"
