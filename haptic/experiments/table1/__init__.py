"""``haptic table1``: the Table 1 spiral benchmark (paper Sect. 6, Table 1, Figs. 24-25).

The operator model (``haptic.operator``) moves the master along the spatial spiral with force
control off, with PD force control, and with PD + sliding-mode compensation, through the control
spine (``haptic.loop``) in its bilateral configuration (``haptic.bilateral.BilateralLoop``), the
slave in free space. Reported per axis: max |F_o| (the paper's "maximum sensed force"), p99 and
RMS beside it, the chatter (RMS above 50 Hz of the felt force and of the motor force,
``haptic.metrics.high_frequency_rms``), the rotational torques (beyond the paper: it reports only
X / Y / Z), the reduction ratios, motor peaks and tracking errors, and the acceptance bands.

The gains are the default design (``haptic.design.default_design``: PD gain from the grip-mode
margin, K_d on the rendered grip mode, the sliding-mode rule from each axis' breakaway force and
the envelope's equivalent-control rate), never fitted to the paper's PD or PD + SM rows; the Y
and Z masses are the ones ``haptic calibrate`` fitted on the "no controller" row only. See
``haptic/design.py`` for the rules and their reasons. ``--compensator NAME`` picks another
variant under the same rules (or ``legacy`` / ``paper``), ``--compare`` runs them all, and
``--envelope`` runs the declared operating envelope (``haptic.design.DEFAULT_ENVELOPE``).

Limit-cycle flag (PD + SM runs): ``haptic.metrics.limit_cycle_metrics`` (a spectral peak of the
felt force on X / Y / Z >= 0.1 N between max(2.5 f_path, 2 Hz) and 50 Hz in the second half of
the full-speed part or in the slow-down), the same definition as ``haptic sweep``. It is not
applied to the none / PD rows: their felt force carries the path's friction harmonics in that band.

The package, by job: ``run`` (one configuration, the table, its bands and targets), ``paths``
(the hand's path), ``studies`` (``--compare``, ``--envelope``, ``--sweep``), ``report`` (tables,
export, plots, recording), ``cli`` (the command line). Every name is importable from
``haptic.experiments.table1`` as before the split.
"""

from __future__ import annotations

# the names the module had before the split, for its importers
from controllers import COMPENSATOR_VARIANTS, CompensatorParams
from haptic.bilateral import DEFAULT_NET, FREE_SPACE, BilateralLoop, BilateralParams, default_params
from haptic.design import DEFAULT_ENVELOPE, Design, default_design, design_for_rig, legacy_design
from haptic.design import compensator_rule as default_compensator  # noqa: F401 (re-exported, tests)
from haptic.loop import RunRecord
from haptic.metrics import high_frequency_rms, run_metrics
from haptic.metrics import run_metrics as _metrics  # the module's name for it before haptic.metrics had it
from haptic.operator import FreehandSpiral, SpiralPath, Trajectory, WristPath
from haptic.params import AXIS_NAMES, CONTROL_PERIOD_S
from haptic.rig import RIG_PRESETS, RigParams, add_rig_arguments, rig_from_args, rig_from_options
from haptic.experiments.table1.paths import (  # noqa: F401
    _SPIRAL,
    HandPathSpec,
    _trajectory,
    spiral_trajectory,
    fastest_admitted_frequency_hz,
)
from haptic.experiments.table1.run import (  # noqa: F401
    PAPER_TABLE1_N,
    CONFIGS,
    _LABEL,
    _ROT,
    COMPENSATOR_CHOICES,
    SWEEP_SPEEDS,
    SWEEP_GAINS,
    TARGET_FELT_CHATTER_N,
    TARGET_MOTOR_CHATTER_N,
    ENVELOPE_FELT_MAX_N,
    _NEGLIGIBLE,
    design_for,
    kp_from_option,
    run_config,
    _with_axes,
    evaluate_bands,
    evaluate_targets,
    run_table1,
)
from haptic.experiments.table1.studies import (  # noqa: F401
    run_compare,
    envelope_paths,
    envelope_verdict,
    run_envelope,
    _sweep,
)
from haptic.experiments.table1.report import (  # noqa: F401
    EXPORT_SIGNALS,
    export_runs,
    _f3,
    _print_table,
    _print_compare,
    _print_envelope,
    _plots,
    _rrd_params,
    save_rrd,
    _print_sweep,
)
from haptic.experiments.table1.cli import (  # noqa: F401
    RUN_OPTIONS,
    _PARSER_DEFAULTS,
    _check,
    _finite,
    path_from_args,
    _load_config,
    _record_params,
    _cmd,
    _design_rig,
    _main_table,
    _DESCRIPTION,
    register,
)

__all__ = [
    "PAPER_TABLE1_N",
    "CONFIGS",
    "COMPENSATOR_CHOICES",
    "HandPathSpec",
    "envelope_paths",
    "default_params",
    "design_for",
    "spiral_trajectory",
    "run_config",
    "run_table1",
    "run_compare",
    "run_envelope",
    "evaluate_bands",
    "evaluate_targets",
    "export_runs",
    "register",
]
