"""``haptic calibrate``: fit the assumed axes on Table 1's "no controller" row only.

Only X is identified by the paper (Appendix A). For Y and Z the parameters of
``haptic.params.MASTER_AXES`` are proposals (notes section 10); the only measurement that speaks
about them is the first row of Table 1: the maximum force the operator feels moving the unpowered
master along the spiral, 32 N on Y and 14 N on Z. That row is inertia dominated (``m a_max`` is
about 85 % of it, friction and damping the rest), so one number per axis is identifiable: the
equivalent mass. The fit runs the "none" configuration of ``haptic table1`` (same spiral, same
operator) and updates ``m <- m * F_paper / F_sim`` (a fixed-point iteration: F is nearly
proportional to m) until the simulated maximum is within ``--tol`` of the paper's; Y and Z are fitted
together (their dynamics are decoupled: the master's mass matrix is diagonal).

Not fitted: X (identified; its "none" value is printed as a check), friction and damping (not
separable from mass with one number), and the rotational axes -- Table 1 has no torque column, so
nothing in the paper constrains them and they stay as assumed.

The PD and PD + SM rows are never used: they are predictions.

``--write`` stores the result in ``haptic/calibration_data.py`` (``AXIS_MASS_OFFSETS_KG``, added to
the MJCF's equivalent mass through the dof armature by ``haptic.bilateral``), which
``haptic table1`` then uses. ``haptic/params.py`` is not edited.
"""

from __future__ import annotations

import argparse
import json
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


def _write_module(res: dict, path: Path) -> None:
    offs = ", ".join(f"{v:.6g}" for v in res["mass_offsets_kg"])
    m = res["mass_kg"]
    text = f'''"""Calibrated equivalent masses, written by ``haptic calibrate --write`` (do not edit by hand).

Fitted on Table 1's "no controller" row only (32 N on Y, 14 N on Z); X is identified (Appendix A)
and the rotations are not constrained by Table 1, so their offsets are zero. The offsets are
added to the MJCF's equivalent mass (bodies + armature * gear^2) by ``haptic.bilateral``.

Fitted masses: x {m["x"]:.6g} kg (not fitted), y {m["y"]:.6g} kg, z {m["z"]:.6g} kg
(haptic.params.MASTER_AXES: y {res["params_mass_kg"]["y"]:.6g} kg, z {res["params_mass_kg"]["z"]:.6g} kg).
Simulated "none" maxima after the fit: {"/".join(f"{v:.3f}" for v in res["none_max_n"])} N (X/Y/Z).
"""

#: Added equivalent mass per axis [kg or kg m^2], AXIS_NAMES order (x, y, z, roll, pitch, yaw).
AXIS_MASS_OFFSETS_KG: tuple[float, ...] = ({offs})
'''
    path.write_text(text)


def _cmd(args: argparse.Namespace) -> int:
    # calibrate() starts from the MJCF/params masses (zero offsets), never from a previous fit:
    # every run passes its offsets explicitly, and "none" does not use the gain rules.
    res = calibrate(tol=args.tol)
    print("\naxis   params.MASTER_AXES   calibrated   (Table 1 'no controller' target)")
    for i, ax in enumerate(AXIS_NAMES):
        tgt = {1: "32 N", 2: "14 N"}.get(i, "identified" if i == 0 else "not in Table 1: kept")
        unit = "kg" if i < 3 else "kg m^2"
        print(f"{ax:6s} {res['params_mass_kg'][ax]:12.6g} {unit:6s} {res['mass_kg'][ax]:10.6g} {unit:6s}  ({tgt})")
    print(f"simulated none max after fit: X/Y/Z = {'/'.join(f'{v:.3f}' for v in res['none_max_n'])} N "
          f"(paper 10/32/14), converged: {res['converged']} in {res['iterations']} iterations")
    if any(abs(v) > 1e-9 for v in res["mass_offsets_kg"]):
        print("the calibrated masses differ from haptic/params.py MASTER_AXES (params.py is not edited)")
    if args.write:
        path = Path(__file__).resolve().parent.parent / "calibration_data.py"
        _write_module(res, path)
        print(f"wrote {path}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
        print(f"wrote {args.json}")
    return 0 if res["converged"] else 1


def register(subparsers) -> None:
    """Add ``haptic calibrate``."""
    p = subparsers.add_parser("calibrate", help="fit Y/Z equivalent masses on Table 1's 'no controller' row")
    p.add_argument("--tol", type=float, default=0.005, help="relative tolerance on the fitted maxima (default 0.5%%)")
    p.add_argument("--write", action="store_true", help="write haptic/calibration_data.py (used by haptic table1)")
    p.add_argument("--json", metavar="PATH", help="write the result as JSON")
    p.set_defaults(func=_cmd)
