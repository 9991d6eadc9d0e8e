"""viser page of ``haptic serve --device URL``: a device, shown from its own samples.

The master model is posed from the device's joint positions, with the handle's trail (coloured by
the measured force), the measured force in a 3-D force space, arrows for the measured force and the
motor command, live uPlots (velocity vs reference, F_sys vs F_in, measured force per axis, sliding
variable), and the device and link status (state, fault cause and message, link up / degraded /
down, loss counters). Inputs: mode none / PD / PD + SM, design default / pulses, pulse buttons (0.1 / 0.01 / 0.005 /
0.001 N square pulses on a chosen axis), *F_in from F/T sensor*, *Stop pulses*, *Re-enable*,
*Recording*.

There is no gizmo in device mode: a real hand moves a real device, so the page never drives the
handle (it says so). Roles are those of the simulated page: one controller, other clients watch.
When the controller leaves, running pulses stop (the device is left at zero button force).
"""

from __future__ import annotations

import numpy as np

from viewer.device_session import DEVICE_DESIGNS, DEVICE_SIGNALS, PULSE_AMPLITUDES_N, dcol
from viewer.panels import PLOT_WINDOW_S, ClientUiBase
from viewer.scene import add_model
from viewer.server import TRAIL_POINTS, TRAIL_S, ViewerServer, arrow_length_m

__all__ = ["DeviceViewerServer", "GIZMO_NOTE"]

_MODE_LABELS = {"none": "none (motors off)", "pd": "PD", "pd_sm": "PD + SM"}
_LABEL_TO_MODE = {v: k for k, v in _MODE_LABELS.items()}
#: Where the 3-D measured-force plot stands in the device page (beside the master, no slave here) [m].
FORCE_SPACE_POSITION_M = (0.2, 1.05, -0.1)
GIZMO_NOTE = ("Device mode: no gizmo. A real hand moves a real device; the page only shows it and "
              "sends pulses (F_ext) through the same control loop.")


def _finite(a: np.ndarray) -> np.ndarray:
    """uPlot gets numbers: NaN (no sample, no sensor) is plotted as 0 and said so in the page."""
    return np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)


class _DeviceClientUi(ClientUiBase):
    """Per-client controls of the device page (enabled for the controller only).

    Its ``gizmo`` stays None: the device is moved by a hand, not by the page.
    """

    def __init__(self, owner: "DeviceViewerServer", client) -> None:
        import viser

        super().__init__(owner, client)
        gui = client.gui
        cfg = owner.session.config
        g = gui.add_folder("Device controls", order=3)
        with g:
            self.mode = gui.add_dropdown("Mode", tuple(_MODE_LABELS.values()), initial_value=_MODE_LABELS[cfg.mode])
            self.comp = gui.add_dropdown("Design", DEVICE_DESIGNS, initial_value=cfg.design,
                                         hint="default: the default design (a hand on the grip); pulses: the pulse "
                                              "experiment's law (no PD gain, the paper's compensator) for a free handle")
            self.axis = gui.add_dropdown("Pulse axis", ("x", "y", "z"), initial_value="xyz"[cfg.pulse_axis])
            self.sensor = gui.add_checkbox("F_in from F/T sensor", cfg.use_sensor,
                                           hint="add the measured operator force to F_in (when the device has a sensor)")
            self.pulse_buttons = []
            for a in PULSE_AMPLITUDES_N:
                b = gui.add_button(f"Pulses {a:g} N", icon=viser.Icon.WAVE_SQUARE)
                b.on_click(lambda _, a=a: self._guard(lambda: owner.start_pulses(a, self._axis())))
                self.pulse_buttons.append(b)
            self.stop = gui.add_button("Stop pulses", icon=viser.Icon.PLAYER_STOP)
            self.reenable = gui.add_button("Re-enable (clear fault)", icon=viser.Icon.REFRESH,
                                           hint="clear a latched fault once its cause is gone and enable again; "
                                                "a simulated device goes home")
            self.record = gui.add_button("Recording: off", icon=viser.Icon.PLAYER_RECORD)
        self.controls = [self.mode, self.comp, self.axis, self.sensor, *self.pulse_buttons, self.stop, self.reenable, self.record]
        s = owner.session
        self.mode.on_update(lambda _: self._guard(self._apply_config))
        self.axis.on_update(lambda _: self._guard(self._apply_config))
        self.comp.on_update(lambda _: self._guard(self._apply_config))
        self.sensor.on_update(lambda _: self._guard(self._apply_config))
        self.stop.on_click(lambda _: self._guard(lambda: s.run_script(None)))
        self.reenable.on_click(lambda _: self._guard(s.reenable))
        self.record.on_click(lambda _: self._guard(owner.toggle_recording))

    def _axis(self) -> int:
        return ("x", "y", "z").index(self.axis.value)

    def _apply_config(self) -> None:
        cfg = self.owner.session.update_config(mode=_LABEL_TO_MODE[self.mode.value], pulse_axis=self._axis(),
                                               use_sensor=bool(self.sensor.value), design=self.comp.value)
        self.owner.on_config(cfg)

    def role_text(self, controller: bool, controller_name: str | None) -> str:
        if controller:
            return f"**You hold control** of the device. {GIZMO_NOTE}"
        return f"**Watching** (view only). Control: {controller_name or 'nobody'}. {GIZMO_NOTE}"


class DeviceViewerServer(ViewerServer):
    """The viser page around a running ``DeviceSession`` / ``DeviceSessionProcess``.

    Same arguments as :class:`viewer.server.ViewerServer`.
    """

    device_mode = True

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_grid("/grid", width=2.0, height=2.6, position=(0.1, 0.35, -0.5), cell_size=0.1)
        self.server.initial_camera.position = (2.0, -1.3, 1.1)
        self.server.initial_camera.look_at = (0.1, 0.45, -0.2)
        s = self.session
        self.bilateral = False
        self.environment = None
        s.refresh_kinematics()
        self.master_vis = add_model(sc, s.sim.model, s.sim.data, "/master")
        self.device_label = sc.add_label("/master/label", f"device {s.url} (posed from its samples)",
                                         position=(-0.45, -0.45, 0.1))
        self._add_trails(sc, FORCE_SPACE_POSITION_M, "measured force (F/T sensor)")
        # Arrows at the grip: blue measured (operator) force, orange motor force written.
        self.arrows = sc.add_arrows("/arrows", np.zeros((2, 2, 3)),
                                    colors=np.array([[40, 110, 230], [240, 150, 30]], dtype=np.uint8),
                                    shaft_radius=0.006, head_radius=0.014, head_length=0.03)

    def _build_shared_gui(self) -> None:
        gui = self.server.gui
        self.status_md = gui.add_markdown("device: starting…", order=2)
        self.readout = gui.add_markdown("", order=4)
        self._add_live_plots("Velocity vs reference (device)", "F_sys vs F_in",
                             "Measured force, F/T sensor (operator on the handle)")

    # ------------------------------------------------------------------ roles and actions
    _client_ui = _DeviceClientUi

    def _on_disconnect(self, client) -> None:
        was_controller = self.controller_id == client.client_id
        if was_controller and self.session.script is not None:
            self.session.run_script(None)  # nobody drives the pulses any more: stop them
        super()._on_disconnect(client)

    def start_pulses(self, amplitude_n: float, axis: int) -> None:
        """Square pulses of ``amplitude_n`` [N] on ``axis`` (0..2) from their positive half."""
        cfg = self.session.update_config(pulse_amplitude_n=float(amplitude_n), pulse_axis=int(axis))
        self.session.run_script("pulses")
        self.on_config(cfg)

    def toggle_pause(self) -> None:  # a device cannot be paused
        pass

    def toggle_recording(self) -> None:
        """Start or stop the rerun recording of every device tick."""
        s = self.session
        self._toggle_recorder("serve-device", DEVICE_SIGNALS, lambda: {"device": s.url, **s.config.summary()})
        label = "Recording: on" if self.recorder else "Recording: off"
        for ui in list(self._uis.values()):
            ui.record.label = label

    # ------------------------------------------------------------------ render
    def render_once(self) -> None:
        """One frame: pose, trail, arrows, plots, status."""
        s = self.session
        info = s.status()
        self.status_md.content = self.status_text(info)
        n_plot = int(PLOT_WINDOW_S / s.dt_s)
        t, rows = s.ring.latest(max(n_plot, int(TRAIL_S / s.dt_s)))
        if t.shape[0] < 2:
            return
        last = rows[-1]
        ax = self.plots.axis_index()
        with self.server.atomic():
            s.refresh_kinematics()
            self.master_vis.update(s.sim.data)
            grip = s.handle_pos_m()
            nt = min(t.shape[0], int(TRAIL_S / s.dt_s))
            step = max(1, nt // TRAIL_POINTS)
            tr = rows[-nt::step]
            ok = np.isfinite(tr[:, dcol("x_m")]).all(axis=1)
            tr = tr[ok]
            if tr.shape[0] >= 2 and self.live_trails:
                self._show_trails(s.grip_home_m + tr[:, dcol("x_m")], _finite(tr[:, dcol("f_o")]))
            pts = np.zeros((2, 2, 3))
            pts[:, 0] = grip
            pts[0, 1] = grip + arrow_length_m(_finite(last[dcol("f_o")]))
            pts[1, 1] = grip + arrow_length_m(_finite(last[dcol("f_act")]))
            self.arrows.points = pts.astype(np.float32)
            self.readout.content = self._readout(rows, n_plot)
            if self.live_plots:
                self.plots.update(t, rows, n_plot, dcol, ax, clean=_finite)

    @staticmethod
    def status_text(info: dict) -> str:
        """The device / link status block of the page (markdown)."""
        if not info:
            return "**device**: starting…"
        if "error" in info:
            return f"**device error**: {info['error']}"
        state, link = info.get("state", "?"), info.get("link", "?")
        c = info.get("counters", {})
        head = f"**device {state.upper()}**"
        if state == "fault":
            head += f" · cause **{info.get('cause')}**: {info.get('message', '')} · force: zero (not commanding)"
        link_txt = {"up": "link up", "degraded": "**link DEGRADED**", "down": "**link DOWN**"}.get(link, link)
        lines = [
            f"{head}  ",
            f"`{info.get('url')}` ({info.get('name')}, {info.get('driver')}, {info.get('pacing')}, "
            f"{info.get('rate_hz', 0):g} Hz) · {link_txt}  ",
        ]
        if "rx_states" in c:
            rtt = info.get("rtt_ms")
            lines.append(
                f"link: rx {c.get('rx_states', 0)} · lost {c.get('lost', 0)} · late {c.get('late', 0)} · "
                f"dup {c.get('duplicated', 0)} · out of order {c.get('out_of_order', 0)} · corrupt {c.get('corrupt', 0)} · "
                f"skipped {c.get('backlog_dropped', 0)} · link-down events {c.get('link_down_events', 0)}"
                + (f" · RTT {rtt:.2f} ms" if rtt is not None else "") + "  "
            )
        lines.append(
            f"safety: ticks {c.get('ticks', 0)} · invalid samples {c.get('invalid_samples', 0)} · stale "
            f"{c.get('stale_ticks', 0)} · clamp {c.get('clamp_ticks', 0)} · slew {c.get('slew_ticks', 0)} · "
            f"wall {c.get('wall_ticks', 0)} · faults {c.get('faults', 0)} · ramp {info.get('ramp', 0):.2f}  "
        )
        if info.get("sensor_seen"):
            sensor = "F/T sensor: measured wrench live"
        elif info.get("has_sensor"):
            sensor = "F/T sensor: declared, but no finite reading yet (NaN; plotted as 0)"
        else:
            sensor = "**no F/T sensor** on this device: measured force is NaN (plotted as 0); F_in = buttons only"
        lines.append(sensor + "  ")
        if info.get("design_rig"):
            from haptic.experiments.bilateral_device import device_summary_line

            lines.append(device_summary_line(info["design_rig"], info.get("design_why", ""), info.get("net"), {}))
        return "\n".join(lines)

    def _readout(self, rows: np.ndarray, n_plot: int) -> str:
        s, st, cfg = self.session, self.session.stats, self.session.config
        w = rows[-n_plot:]
        fm = np.abs(w[:, dcol("f_o")])
        felt = np.nanmax(fm, axis=0) if np.isfinite(fm).any() else np.full(3, np.nan)
        v = w[-1, dcol("v")]
        rec = f"on -> `{self.recorder.path}`" if self.recorder else "off"
        script = s.script
        op = (f"pulses {cfg.pulse_amplitude_n:g} N on {'xyz'[cfg.pulse_axis]}" if script == "pulses" else "no pulses")
        return (
            f"**{_MODE_LABELS[cfg.mode]}** ({cfg.design} design) · {op} · loop: {s.priority}  \n"
            f"ticks {st.steps} · real-time factor {st.rtf:.3f} · late ticks "
            f"{st.missed + st.skipped} ({100 * st.miss_fraction:.3f} %) · max gap {1e3 * st.max_late_s:.1f} ms  \n"
            f"v = ({v[0]:+.4f}, {v[1]:+.4f}, {v[2]:+.4f}) m/s · max measured force (5 s) "
            f"x {felt[0]:.3f} · y {felt[1]:.3f} · z {felt[2]:.3f} N  \n"
            f"viewer {self.fps:.0f} Hz, {1e3 * self.frame_cost_s:.1f} ms/frame · clients {len(self._order)} · "
            f"recording {rec}"
        )
