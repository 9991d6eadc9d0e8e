"""What the simulated page (``viewer.server``) and the device page (``viewer.device_server``) share:
the four live uPlots and the per-client role widgets.

The plots (the last ``PLOT_WINDOW_S`` of the ring, min/max-decimated to ``PLOT_POINTS``):
velocity vs reference, F_sys vs F_in (F_sys on a right-hand axis), the force felt / measured per
axis with the 0.01 N perception threshold, and the sliding variable. Only the titles differ
between the pages. Velocities are plotted in mm/s and the felt force in mN: uPlot's tick labels
keep three decimals, so sub-millimetre or sub-newton ticks in SI units all read "0" (a force
scale with only a "0" tick, a velocity axis with "0" twice). Every y axis names its unit.

Roles: every client gets a role line and a *Take control* button; the controller's controls are
enabled, a spectator's are disabled (the role handling itself lives in
``viewer.server.ViewerServer``).
"""

from __future__ import annotations

import numpy as np

from viewer.recording import PERCEPTION_THRESHOLD_N
from viewer.ring import minmax_decimate

__all__ = ["PLOT_POINTS", "PLOT_WINDOW_S", "ClientUiBase", "LivePlots"]

PLOT_WINDOW_S = 5.0
PLOT_POINTS = 500


class LivePlots:
    """The "Live plots" folder: the plot-axis dropdown and the four uPlots.

    Args:
        gui: the server's (shared) ``gui`` handle.
        velocity_title, force_title, felt_title: the titles that differ between the pages.
    """

    def __init__(self, gui, *, velocity_title: str, force_title: str, felt_title: str) -> None:
        import viser.uplot as vu

        plots = gui.add_folder("Live plots", order=10)
        plots.__enter__()
        self.axis = gui.add_dropdown("Plot axis", ("x", "y", "z"), initial_value="x", order=11)
        x_scale = vu.Scale(time=False, auto=False, range=(-PLOT_WINDOW_S, 0.0))
        legend = vu.Legend(show=True, live=False)
        z = np.zeros(2)
        t = np.array([-PLOT_WINDOW_S, 0.0])
        thr_mn = PERCEPTION_THRESHOLD_N * 1e3

        def y_axis(label: str, **kw):
            # Wide enough for "-0.025" and a unit label; ticks at least 20 px apart (short plots).
            return vu.Axis(label=label, size=64, labelSize=18, space=20, **kw)

        def y_scale(min_half_span: float):
            # Auto-ranged, but never narrower than +-min_half_span (uPlot's soft limits, mode 1):
            # at rest the signals are noise, and a range of 1e-6 has no readable ticks.
            return vu.Scale(auto=True, range={"min": {"soft": -min_half_span, "mode": 1, "pad": 0.1},
                                              "max": {"soft": min_half_span, "mode": 1, "pad": 0.1}})

        x_axis = vu.Axis(label="t [s] (0 = now)", labelSize=18)
        self.v = gui.add_uplot(
            (t, z, z),
            (vu.Series(label="t [s]"), vu.Series(label="v [mm/s]", stroke="#1f77b4", width=1.5),
             vu.Series(label="v_ref [mm/s]", stroke="#ff7f0e", width=1.5)),
            title=velocity_title, scales={"x": x_scale, "y": y_scale(0.5)},
            axes=(x_axis, y_axis("mm/s")), legend=legend, aspect=2.0, order=12,
        )
        self.f = gui.add_uplot(
            (t, z, z),
            (vu.Series(label="t [s]"), vu.Series(label="F_in [N]", stroke="#1f77b4", width=1.5, scale="y"),
             vu.Series(label="F_sys [N] (right)", stroke="#d62728", width=1.0, scale="y2")),
            title=force_title,
            scales={"x": x_scale, "y": y_scale(0.01), "y2": y_scale(0.1)},
            axes=(x_axis, y_axis("F_in [N]", scale="y"), y_axis("F_sys [N]", scale="y2", side=1, grid={"show": False})),
            legend=legend, aspect=2.0, order=13,
        )
        self.felt = gui.add_uplot(
            (t, z, z, z, z + thr_mn, z - thr_mn),
            (vu.Series(label="t [s]"), vu.Series(label="F_x [mN]", stroke="#d62728", width=1.2),
             vu.Series(label="F_y [mN]", stroke="#2ca02c", width=1.2),
             vu.Series(label="F_z [mN]", stroke="#1f77b4", width=1.2),
             vu.Series(label="+10 mN (perception)", stroke="#888", width=1, dash=[4, 4]),
             vu.Series(label="-10 mN", stroke="#888", width=1, dash=[4, 4])),
            title=felt_title,
            scales={"x": x_scale, "y": y_scale(1.2 * thr_mn)}, axes=(x_axis, y_axis("mN")),
            legend=legend, aspect=2.0, order=14,
        )
        self.s = gui.add_uplot(
            (t, z),
            (vu.Series(label="t [s]"), vu.Series(label="s = v - v_ref [mm/s]", stroke="#2ca02c", width=1.0)),
            title="Sliding variable", scales={"x": x_scale, "y": y_scale(0.05)},
            axes=(x_axis, y_axis("mm/s")), legend=legend, aspect=2.5, order=15,
        )
        plots.__exit__(None, None, None)

    def axis_index(self) -> int:
        """The plotted axis, 0..2 (the dropdown's value)."""
        return ("x", "y", "z").index(self.axis.value)

    def update(self, t: np.ndarray, rows: np.ndarray, n_plot: int, col, ax: int, clean=None) -> None:
        """Send the last ``n_plot`` rows of ``(t, rows)`` (columns by ``col(name)``) to the plots.

        ``clean`` (optional) maps the stacked signals before decimation (the device page turns
        NaN into 0 there).
        """
        w = rows[-n_plot:]
        tw = t[-n_plot:] - t[-1]
        sel = np.stack([w[:, col("v")][:, ax], w[:, col("v_hat")][:, ax],
                        w[:, col("f_in")][:, ax], w[:, col("f_sys")][:, ax],
                        w[:, col("s")][:, ax]], axis=1)
        felt = w[:, col("f_o")]
        ys = np.concatenate([sel, felt], axis=1)
        td, yd = minmax_decimate(tw, ys if clean is None else clean(ys), PLOT_POINTS)
        # mm/s and mN (module docstring: SI ticks below 1e-3 all read "0").
        self.v.data = (td, yd[:, 0] * 1e3, yd[:, 1] * 1e3)
        self.f.data = (td, yd[:, 2], yd[:, 3])
        thr = np.full(td.shape[0], PERCEPTION_THRESHOLD_N * 1e3)
        self.felt.data = (td, yd[:, 5] * 1e3, yd[:, 6] * 1e3, yd[:, 7] * 1e3, thr, -thr)
        self.s.data = (td, yd[:, 4] * 1e3)


class ClientUiBase:
    """Per-client widgets both pages have: the role line and *Take control*; ``controls`` (set by
    the subclass) are enabled for the controller only."""

    def __init__(self, owner, client) -> None:
        import viser

        self.owner = owner
        self.client = client
        self.gizmo = None
        self.wrist_gizmo = None
        self.dragging = False
        gui = client.gui
        self.role_md = gui.add_markdown("**role**: …", order=0)
        self.take = gui.add_button("Take control", icon=viser.Icon.HAND_GRAB, order=1, visible=False)
        self.take.on_click(lambda _: owner.give_control(self.client.client_id))
        self.controls: list = []

    def is_controller(self) -> bool:
        return self.owner.controller_id == self.client.client_id

    def _guard(self, fn) -> None:
        if self.is_controller():
            fn()

    def set_role(self, controller: bool, controller_name: str | None) -> None:
        for h in self.controls:
            h.disabled = not controller
        self.take.visible = (not controller) and controller_name is None
        self.role_md.content = self.role_text(controller, controller_name)

    def role_text(self, controller: bool, controller_name: str | None) -> str:
        raise NotImplementedError
