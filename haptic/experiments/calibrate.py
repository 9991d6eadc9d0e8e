"""``haptic calibrate``: fit the assumed axes on Table 1's "no controller" row only.

Only X is identified by the paper (Appendix A). For Y and Z the parameters of
``haptic.params.MASTER_AXES`` are proposals (docs/models.md, "The Table 1 spiral and the
calibration"); the only measurement that speaks about them is the first row of Table 1: the
maximum force the operator feels moving the unpowered master along the spiral, 32 N on Y and 14 N
on Z. That row is inertia dominated (``m a_max`` is
about 85 % of it, friction and damping the rest), so one number per axis is identifiable: the
equivalent mass. The fit runs the "none" configuration of ``haptic table1`` (same spiral, same
operator) and updates ``m <- m * F_paper / F_sim`` (a fixed-point iteration: F is nearly
proportional to m) until the simulated maximum is within ``--tol`` of the paper's; Y and Z are fitted
together (their dynamics are decoupled: the master's mass matrix is diagonal).

Not fitted: X (identified; its "none" value is printed as a check), friction and damping (not
separable from mass with one number), and the rotational axes -- Table 1 has no torque column, so
nothing in the paper constrains them and they stay as assumed.

The PD and PD + SM rows are never used: they are predictions.

``--write`` stores the result as JSON in the user's configuration directory
(``$XDG_CONFIG_HOME/haptic/calibration.json``, default ``~/.config/haptic/calibration.json``),
``--write PATH`` in a file you name (use it with ``HAPTIC_CALIBRATION=PATH``).
``haptic.design.calibrated_mass_offsets`` reads ``$HAPTIC_CALIBRATION``, else the user file, else
the packaged default ``haptic/calibration_data.py`` (never rewritten); the offsets are added to the
MJCF's equivalent mass through the dof armature by ``haptic.bilateral`` and ``haptic table1`` then
uses them. ``haptic/params.py`` is not edited.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np

from haptic.params import AXIS_NAMES, MASTER_AXES

__all__ = ["calibrate", "register"]

_TARGET_N = {1: 32.0, 2: 14.0}  # Table 1, "no controller" row, Y and Z


def _none_max(offsets: tuple[float, ...], traj) -> np.ndarray:
    from haptic.experiments.table1 import default_params, run_config

    p = default_params("none").replace(axis_mass_offsets_kg=offsets)
    met, _ = run_config("none", traj, p)
    return np.array(met["max"][:3])


def calibrate(*, tol: float = 0.005, max_iter: int = 8, verbose: bool = True) -> dict:
    """Fit the Y and Z equivalent masses on the "no controller" row; return the result.

    Returns:
        ``{"mass_kg": {axis: fitted}, "mass_offsets_kg": [6], "none_max_n": [x, y, z],
        "params_mass_kg": {axis: MASTER_AXES value}, "iterations": n, "converged": bool}``.
    """
    from haptic.experiments.table1 import spiral_trajectory

    traj = spiral_trajectory()
    base_mass = np.array([a.mass_kg for a in MASTER_AXES])
    mass = base_mass.copy()
    f = _none_max((0.0,) * 6, traj)
    it, converged = 0, False
    for it in range(1, max_iter + 1):
        err = {i: f[i] / t - 1.0 for i, t in _TARGET_N.items()}
        if verbose:
            print(f"iter {it}: none max X/Y/Z = {f[0]:.3f}/{f[1]:.3f}/{f[2]:.3f} N, "
                  f"m_y = {mass[1]:.4f} kg, m_z = {mass[2]:.4f} kg")
        if all(abs(e) <= tol for e in err.values()):
            converged = True
            break
        for i, t in _TARGET_N.items():
            mass[i] *= t / f[i]
        f = _none_max(tuple(mass - base_mass), traj)
    offsets = [float(v) for v in mass - base_mass]
    return {
        "mass_kg": {AXIS_NAMES[i]: float(mass[i]) for i in range(6)},
        "mass_offsets_kg": offsets,
        "none_max_n": f.tolist(),
        "params_mass_kg": {AXIS_NAMES[i]: float(base_mass[i]) for i in range(6)},
        "iterations": it,
        "converged": converged,
    }


def write_calibration(res: dict, path: Path, config: dict | None = None) -> None:
    """The fit as the JSON file ``haptic.design.calibrated_mass_offsets`` reads."""
    from haptic.cliutil import write_json

    doc = {
        "axis_mass_offsets_kg": res["mass_offsets_kg"],
        "about": "haptic calibrate: equivalent-mass offsets per axis (x, y, z, roll, pitch, yaw) [kg, kg m^2], "
                 "fitted on Table 1's 'no controller' row (32 N on Y, 14 N on Z); X and the rotations are not fitted",
        "fit": res,
    }
    if config is not None:
        doc["config"] = config
    write_json(path, doc, message=False)


def _write_target(args) -> Path | None:
    """Where ``--write`` goes: the named file, or the user's config directory."""
    from haptic.cliutil import check_output_file, check_output_tree, user_config_dir

    if args.write is None:
        return None
    if args.write == "":
        # the directory is created at the end, so its nearest existing ancestor is checked now
        # ($XDG_CONFIG_HOME naming a file, a read-only home): the fit is not lost after the run
        target = user_config_dir() / "calibration.json"
        try:
            return check_output_tree("--write", target)
        except ValueError as exc:
            raise ValueError(f"{exc} (the user configuration file; $XDG_CONFIG_HOME="
                             f"{os.environ.get('XDG_CONFIG_HOME', '')!r}; give --write PATH instead)") from None
    if args.write == "-":
        raise ValueError("--write needs a file (it is read back by haptic table1), not '-'")
    return check_output_file("--write", args.write)


def _cmd(args: argparse.Namespace) -> int:
    from haptic.cliutil import check_output_file, record_params, run_config_record, write_json

    if not (math.isfinite(args.tol) and 0 < args.tol < 1):
        raise ValueError(f"--tol must be a relative tolerance in (0, 1), got {args.tol!r}")
    check_output_file("--json", args.json)
    target = _write_target(args)
    # calibrate() starts from the MJCF/params masses (zero offsets), never from a previous fit:
    # every run passes its offsets explicitly, and "none" does not use the gain rules.
    res = calibrate(tol=args.tol, max_iter=args.max_iter, verbose=not args.quiet)
    print("\naxis   params.MASTER_AXES   calibrated   (Table 1 'no controller' target)")
    for i, ax in enumerate(AXIS_NAMES):
        tgt = {1: "32 N", 2: "14 N"}.get(i, "identified" if i == 0 else "not in Table 1: kept")
        unit = "kg" if i < 3 else "kg m^2"
        print(f"{ax:6s} {res['params_mass_kg'][ax]:12.6g} {unit:6s} {res['mass_kg'][ax]:10.6g} {unit:6s}  ({tgt})")
    print(f"simulated none max after fit: X/Y/Z = {'/'.join(f'{v:.3f}' for v in res['none_max_n'])} N "
          f"(paper 10/32/14), converged: {res['converged']} in {res['iterations']} iterations")
    if any(abs(v) > 1e-9 for v in res["mass_offsets_kg"]):
        print("the calibrated masses differ from haptic/params.py MASTER_AXES (params.py is not edited)")
    cfg = run_config_record("calibrate", record_params(args))
    if target is not None:
        if not res["converged"]:
            print(f"haptic calibrate: not converged within --tol {args.tol:g} in {res['iterations']} iterations; "
                  f"{target} not written", file=sys.stderr)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            write_calibration(res, target, cfg)
            use = "" if args.write == "" else f" (haptic table1 uses it with HAPTIC_CALIBRATION={target})"
            print(f"wrote {target}{use}")
    if args.json:
        write_json(args.json, {"config": cfg, **res})
    if not res["converged"]:
        print(f"haptic calibrate: the fit did not converge within --tol {args.tol:g} in {res['iterations']} "
              "iterations", file=sys.stderr)
        return 1
    return 0


def register(subparsers) -> None:
    """Add ``haptic calibrate``."""
    from haptic.cliutil import (
        ArgumentDefaultsRawFormatter,
        add_config_option,
        add_json_option,
        add_quiet_option,
        help_text,
        positive_int,
    )

    p = subparsers.add_parser("calibrate", help="fit Y/Z equivalent masses on Table 1's 'no controller' row",
                              description=help_text(__doc__), formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("--tol", type=float, default=0.005,
                   help="relative tolerance on the fitted maxima, in (0, 1) (default 0.005 = 0.5%%)")
    p.add_argument("--max-iter", type=positive_int, default=8, help="most fixed-point iterations")
    p.add_argument("--write", nargs="?", const="", default=None, metavar="PATH",
                   help="store the fit as JSON: in PATH, or without PATH in $XDG_CONFIG_HOME/haptic/calibration.json "
                        "(read by haptic table1; the installed package is never written)")
    add_json_option(p, "the fit")
    add_config_option(p, "calibrate")
    add_quiet_option(p)
    p.set_defaults(func=_cmd)
