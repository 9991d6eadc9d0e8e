"""Square-pulse experiments of the paper (Sect. 5-6, Figs. 10-23): ``haptic pulses``.

The experiment and its metrics are described in ``haptic.experiments.pulses.run`` (what
``haptic pulses --help`` prints). The package, by job: ``run`` (one run, the suite, the metrics,
the table), ``plots`` (the PNGs), ``files`` (CSV/npz export, the rerun recording), ``cli`` (the
command line). Every name is importable from ``haptic.experiments.pulses`` as before the split
(``pulse_loop`` is ``haptic.pulse``'s).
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
