"""Square-pulse experiments of the paper (Sect. 5-6, Figs. 10-23).

The operator-side force F_in is a square wave of +/-A (default period 2 s, so 1 s = 8 reference
time constants per sign, 3 periods); F_in feeds the reference model 20/(s+8) and the sliding-mode
compensator produces F_sys = F_in + F_comp for the mechanism (Fig. 7). Without compensation the
mechanism gets F_sys = F_in.

Metrics (per run):
    ``steady_velocity_m_per_s``: mean of v*sign(F_in) over the last 40 % of every half-period after
        the first period (the "steady velocity" of Figs. 10-19).
    ``reference_velocity_m_per_s``: the same statistic of the reference model's velocity.
    ``tracking_error_rms_rel``: RMS(v - v_hat) over t > one period, divided by 2.5 A (the reference
        model's steady velocity), so 1.0 means an error as large as the signal.
    ``f_sys_peak_n``: max |F_sys| after the first period; ``f_sys_steady_pos_n``/``_neg_n``: mean
        F_sys over the steady windows of the +A and -A half-periods.
    ``chatter_rms_m_per_s``: RMS of v - v_hat inside the steady windows (the limit cycle).
    ``sliding_fraction``: share of control steps in sliding mode (``controllers.SLIDING_WINDOW_STEPS``).
    ``moved``: the handle travelled more than 1 mm peak to peak.

The package, by job: ``run`` (one run, the suite, the metrics, the table), ``plots`` (the PNGs),
``files`` (CSV/npz export, the rerun recording), ``cli`` (the command line). Every name is
importable from ``haptic.experiments.pulses`` as before the split (``pulse_loop`` is
``haptic.pulse``'s).
"""

from __future__ import annotations

# the names the module had before the split, for its importers
from controllers import COMPENSATOR_VARIANTS, CompensatorParams
from haptic.design import PULSE_PLANT_DEFAULTS as PLANT_DEFAULTS
from haptic.friction import FRICTION_LAWS
from haptic.inputs import square_wave
from haptic.loop import FLAG_SLIDING, DeviceMaster
from haptic.params import (
    COMPENSATOR_PRESETS,
    CONTROL_PERIOD_S,
    REFERENCE_TRANSLATION,
    X_AXIS_IDENTIFIED,
    X_MOTOR_LIMIT_N,
    ReferenceModelParams,
    check_positive,
)
from haptic.pulse import pulse_loop
from haptic.experiments.pulses.run import (  # noqa: F401
    PULSE_AMPLITUDES_N,
    STEADY_SHARE,
    MUJOCO_IMPLICIT_TIMESTEP_S,
    MAX_AMPLITUDE_N,
    COMPARE_BELOW_N,
    TS_RANGE_S,
    MAX_RUN_STEPS,
    PulseRun,
    _as_master,
    run_pulse,
    _metrics,
    make_plant,
    run_pulse_suite,
    _annotate,
    format_table,
)
from haptic.experiments.pulses.plots import (  # noqa: F401
    PLOT_COLOURS,
    steady_windows,
    plot_runs,
)
from haptic.experiments.pulses.files import (  # noqa: F401
    _json_safe,
    export_runs,
    RRD_NAMES,
    RRD_UNCOMPENSATED_COLOURS,
    _rrd_prefix,
    PulseRecording,
    save_rrd,
)
from haptic.experiments.pulses.cli import (  # noqa: F401
    _compensator_from_args,
    _n_runs,
    _resolved,
    _check_args,
    _cmd,
    register,
)

__all__ = [
    "PulseRun",
    "PULSE_AMPLITUDES_N",
    "square_wave",
    "run_pulse",
    "make_plant",
    "run_pulse_suite",
    "register",
]
