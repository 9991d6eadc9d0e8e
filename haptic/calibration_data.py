"""Calibrated equivalent masses, written by ``haptic calibrate --write`` (do not edit by hand).

Fitted on Table 1's "no controller" row only (32 N on Y, 14 N on Z); X is identified (Appendix A)
and the rotations are not constrained by Table 1, so their offsets are zero. The offsets are
added to the MJCF's equivalent mass (bodies + armature * gear^2) by ``haptic.bilateral``.

Fitted masses: x 0.883589 kg (not fitted), y 2.65321 kg, z 1.27549 kg
(haptic.params.MASTER_AXES: y 2.8 kg, z 1.25 kg).
Simulated "none" maxima after the fit: 9.875/32.026/13.999 N (X/Y/Z).
"""

#: Added equivalent mass per axis [kg or kg m^2], AXIS_NAMES order (x, y, z, roll, pitch, yaw).
AXIS_MASS_OFFSETS_KG: tuple[float, ...] = (0, -0.146793, 0.0254905, 0, 0, 0)
