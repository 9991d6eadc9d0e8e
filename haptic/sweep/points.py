"""From a point to what its run is built from: the operator's path (``build_trajectory``), the
perturbed plant axes (``build_axes``) and the bilateral parameters (``build_params``)."""

from __future__ import annotations

import dataclasses
from typing import Any

from haptic.sweep.spec import _spiral


# ---------------------------------------------------------------------------------------------
# One run

def build_trajectory(point: dict):
    """The operator's intended path of ``point`` on the control grid (``Trajectory``)."""
    from haptic.operator import FreehandSpiral
    from haptic.params import CONTROL_PERIOD_S

    base = _spiral(point)
    path = FreehandSpiral(base=base, seed=point["path_seed"], wrist_deg=point["wrist_deg"]) if point["freehand"] else base
    return path.sample(CONTROL_PERIOD_S)


def build_axes(point: dict) -> tuple:
    """Per-axis plant parameters of ``point`` (friction, damping, offset scaled; MasterSim ``axes``)."""
    from haptic.params import MASTER_AXES

    fs = point["friction_scale"]
    return tuple(
        dataclasses.replace(
            a,
            coulomb_n=a.coulomb_n * fs * point["coulomb_scale"],
            stribeck_n=a.stribeck_n * fs * point["stribeck_scale"],
            damping_n_s_per_m=a.damping_n_s_per_m * point["viscous_scale"],
            offset_n=a.offset_n * point["offset_scale"],
            stribeck_velocity_m_per_s=a.stribeck_velocity_m_per_s * point["stribeck_velocity_scale"],
        )
        for a in MASTER_AXES
    )


def _hand(point: dict, h):
    """The true hand of ``point``: ``h`` (the design's nominal hand) with its scales applied."""
    m, k, b = point["hand_mass_scale"], point["hand_stiffness_scale"], point["hand_damping_scale"]
    return dataclasses.replace(
        h,
        mass_kg=h.mass_kg * m, inertia_kg_m2=h.inertia_kg_m2 * m,
        muscle_stiffness_n_per_m=h.muscle_stiffness_n_per_m * k, grip_stiffness_n_per_m=h.grip_stiffness_n_per_m * k,
        muscle_stiffness_n_m_per_rad=h.muscle_stiffness_n_m_per_rad * k,
        grip_stiffness_n_m_per_rad=h.grip_stiffness_n_m_per_rad * k,
        muscle_damping_n_s_per_m=h.muscle_damping_n_s_per_m * b, grip_damping_n_s_per_m=h.grip_damping_n_s_per_m * b,
        muscle_damping_n_m_s_per_rad=h.muscle_damping_n_m_s_per_rad * b,
        grip_damping_n_m_s_per_rad=h.grip_damping_n_m_s_per_rad * b,
    )


def build_params(point: dict, mode: str = "pd_sm"):
    """``BilateralParams`` of ``point`` for ``mode`` ("pd" or "pd_sm").

    The controller is designed for the *nominal* plant and hand (``haptic.bilateral.default_params``): K_p,
    K_d and Gamma do not follow the perturbations. The true hand is ``point``'s; mass changes go
    through ``axis_mass_offsets_kg`` (the calibrated offsets plus ``(mass_scale - 1) m_eq``).
    """
    from haptic.bilateral import default_params
    from haptic.params import MASTER_AXES, PAPER_COMPENSATOR

    # K_d from the design's rule for this K_p (default_params computes it when only kp is given).
    p = default_params(mode) if point["kp"] is None else default_params(mode, kp=(point["kp"],) * 6)
    # A sweep measures the law itself, as ``table1 --no-net`` does: with the runtime safety net a
    # failing point would show the PD row the net falls back to, hiding where the law fails. Off for
    # the single and the batched runs alike (the batch runs a net when its loops carry one).
    p = p.replace(net=None)
    if point["kd_scale"] != 1.0:
        p = p.replace(pd=tuple(dataclasses.replace(q, kd_s=q.kd_s * point["kd_scale"]) for q in p.pd))
    comp = tuple(PAPER_COMPENSATOR for _ in range(6)) if point["design"] == "paper" else p.compensator
    out = []
    for c in comp:  # only what the point changes, so the nominal point is the design itself
        changes: dict[str, Any] = {}
        if point["variant"] is not None:
            changes["variant"] = point["variant"]
        if point["gamma_scale"] != 1.0:
            changes["switching_gain_n"] = c.switching_gain_n * point["gamma_scale"]
        if point["relay_filter_tau_s"] is not None:
            changes["relay_filter_tau_s"] = point["relay_filter_tau_s"]
        if point["boundary_layer_scale"] != 1.0:
            changes["boundary_layer_m_per_s"] = c.boundary_layer_m_per_s * point["boundary_layer_scale"]
        out.append(c.replace(**changes) if changes else c)
    comp = tuple(out)
    offs = tuple(
        o + (point["mass_scale"] - 1.0) * (a.mass_kg + o) for o, a in zip(p.axis_mass_offsets_kg, MASTER_AXES)
    )
    return p.replace(compensator=comp, hand=_hand(point, p.hand), axis_mass_offsets_kg=offs)
