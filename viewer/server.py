"""viser front end of ``haptic serve``: the master and the (magnified) slave, the operator's hand as
a gizmo, live trails, force arrows, uPlot plots, controls, and roles (one controller, spectators).

Threads: the physics runs in :class:`viewer.session.Session`'s thread; :class:`ViewerServer` runs a
render thread at ``fps`` that reads the session ring (never locks the physics) and updates viser
inside ``server.atomic()``. viser's own event loop thread runs the GUI callbacks, which only write
whole new objects into the session (latest wins).

Roles: the first client to connect holds control (the gizmo lives in its ``client.scene`` and its
controls are enabled); later clients watch (controls disabled, no gizmo, they see the hand marker).
When the controller disconnects, its hand is released at once (zero operator force, also
mid-drag) and control passes to the oldest remaining client.

Arrow lengths are logarithmic so 0.01 N and 30 N are both readable:
``L = 0.1 m * log10(1 + |F| / 0.01 N)`` (0.01 N -> 3 cm, 0.1 N -> 10 cm, 1 N -> 20 cm, 10 N -> 30 cm).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from viewer.panels import PLOT_POINTS, PLOT_WINDOW_S, ClientUiBase, LivePlots  # noqa: F401 - PLOT_* re-exported
from viewer.recording import PERCEPTION_THRESHOLD_N, Recorder
from viewer.scene import add_model
from viewer.session import SIGNALS_RING, Session, SessionConfig, col

if False:  # typing only
    from viewer.process import SessionProcess

__all__ = ["ViewerServer", "LOOPBACK_HOSTS", "is_loopback", "arrow_length_m"]

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")

#: Geometric magnification of the slave in the page (its base plate is 40 mm wide).
SLAVE_GEOMETRY_SCALE = 10.0
#: Where the slave stands in the page, world frame [m].
SLAVE_POSITION_M = (0.95, 0.85, -0.3)
#: Where the 3-D force-felt plot (Fig. 25 analogue) stands [m].
FORCE_SPACE_POSITION_M = (1.05, -0.55, -0.1)
#: Half size of the force-space cube [m].
FORCE_SPACE_HALF_M = 0.3
TRAIL_S = 8.0
TRAIL_POINTS = 600

_MODE_LABELS = {"none": "none (no controller)", "pd": "PD", "pd_sm": "PD + SM"}
_LABEL_TO_MODE = {v: k for k, v in _MODE_LABELS.items()}


def is_loopback(host: str) -> bool:
    """True for addresses that only this machine can reach."""
    if host in LOOPBACK_HOSTS:
        return True
    try:
        import ipaddress

        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def arrow_length_m(force_n: np.ndarray) -> np.ndarray:
    """Log-scaled arrow vector (3,) [m] for a force (3,) [N] (see the module docstring)."""
    f = float(np.linalg.norm(force_n))
    if f < 1e-6:
        return np.zeros(3)
    return force_n / f * 0.1 * math.log10(1.0 + f / PERCEPTION_THRESHOLD_N)


def _color_by_force(f_n: np.ndarray) -> np.ndarray:
    """(N,) |F| [N] -> (N, 3) uint8: green below 0.01 N, yellow ~0.1 N, red >= 1 N (log scale)."""
    u = np.clip((np.log10(np.maximum(f_n, 1e-4)) + 2.0) / 2.0, 0.0, 1.0)
    r = np.clip(2 * u, 0, 1)
    g = np.clip(2 - 2 * u, 0, 1)
    return (np.stack([r, g, np.full_like(u, 0.2)], axis=1) * 230).astype(np.uint8)


class _ClientUi(ClientUiBase):
    """The per-client controls (enabled for the controller only) and its gizmo."""

    def __init__(self, owner: "ViewerServer", client) -> None:
        import viser

        super().__init__(owner, client)
        gui = client.gui
        cfg = owner.session.config
        f = gui.add_folder("Controller and scaling", order=30, expand_by_default=False)
        with f:
            self.mode = gui.add_dropdown("Mode", tuple(_MODE_LABELS.values()), initial_value=_MODE_LABELS[cfg.mode])
            self.variant = gui.add_dropdown(
                "SM variant", ("relay", "plain", "eqest", "boundary", "super_twisting"), initial_value=cfg.variant
            )
            self.gamma = gui.add_vector3("Gamma [N] x,y,z", cfg.switching_gain_n, min=(0, 0, 0), step=0.05)
            self.tf = gui.add_vector3("T_f [ms] x,y,z", tuple(1e3 * t for t in cfg.relay_filter_tau_s),
                                      min=(0.1, 0.1, 0.1), step=0.5)
            self.kp = gui.add_vector3("K_p x,y,z", cfg.kp, min=(0, 0, 0), step=0.5)
            self.alpha_p = gui.add_number("alpha_p (slave/master pos)", cfg.position_scale, min=1e-6, step=1e-5)
            self.alpha_f = gui.add_number("alpha_f (master/slave force)", cfg.force_scale, min=1.0, step=100.0)
            self.wall = gui.add_checkbox("Slave environment (wall +x, sample -z)", cfg.wall_enabled)
            self.hold = gui.add_checkbox("Hold hand after drag", False,
                                         hint="off: the hand lets go of the grip when the drag ends")
        g = gui.add_folder("Scripts", order=3)
        with g:
            self.spiral = gui.add_button("Run spiral", icon=viser.Icon.REPEAT)
            self.amp = gui.add_dropdown("Pulse amplitude [N]", ("0.1", "0.01", "0.005", "0.001"), initial_value="0.1")
            self.pulses = gui.add_button("Square pulses", icon=viser.Icon.WAVE_SQUARE)
            self.stop_script = gui.add_button("Stop script / release", icon=viser.Icon.PLAYER_STOP)
            self.pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.reset = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.record = gui.add_button("Recording: off", icon=viser.Icon.PLAYER_RECORD)
        self.controls = [self.mode, self.variant, self.gamma, self.tf, self.kp, self.alpha_p, self.alpha_f,
                         self.wall, self.hold, self.spiral, self.amp, self.pulses, self.stop_script, self.pause,
                         self.reset, self.record]
        s = owner.session
        for h in (self.mode, self.variant, self.gamma, self.tf, self.kp, self.alpha_p, self.alpha_f, self.wall):
            h.on_update(lambda _: self._apply_config())
        self.spiral.on_click(lambda _: self._guard(lambda: s.run_script("spiral")))
        self.pulses.on_click(lambda _: self._guard(self._run_pulses))
        self.stop_script.on_click(lambda _: self._guard(self._stop))
        self.pause.on_click(lambda _: self._guard(owner.toggle_pause))
        self.reset.on_click(lambda _: self._guard(s.reset))
        self.record.on_click(lambda _: self._guard(owner.toggle_recording))

    # -- helpers
    def _guard(self, fn) -> None:
        if self.is_controller():
            fn()
            self.owner.last_action = fn.__name__ if hasattr(fn, "__name__") else "action"

    def _run_pulses(self) -> None:
        s = self.owner.session
        s.update_config(pulse_amplitude_n=float(self.amp.value))
        s.run_script("pulses")

    def _stop(self) -> None:
        self.owner.session.run_script(None)
        self.owner.session.hand_target_m = None

    def _apply_config(self) -> None:
        if not self.is_controller():
            return
        try:
            cfg = self.owner.session.update_config(
                mode=_LABEL_TO_MODE[self.mode.value],
                variant=self.variant.value,
                switching_gain_n=tuple(float(x) for x in self.gamma.value),
                relay_filter_tau_s=tuple(max(1e-4, float(x) * 1e-3) for x in self.tf.value),
                kp=tuple(float(x) for x in self.kp.value),
                position_scale=float(self.alpha_p.value),
                force_scale=float(self.alpha_f.value),
                wall_enabled=bool(self.wall.value),
            )
        except ValueError as exc:
            self.client.add_notification("Invalid setting", str(exc), color="red", auto_close_seconds=5.0)
            return
        self.owner.on_config(cfg)

    def role_text(self, controller: bool, controller_name: str | None) -> str:
        if controller:
            return ("**You hold control**: drag the arrows at the handle (your hand) or turn the rings "
                    "above it (your wrist: roll, pitch, yaw).")
        return f"**Watching** (view only). Control: {controller_name or 'nobody'}."

    def set_role(self, controller: bool, controller_name: str | None) -> None:
        super().set_role(controller, controller_name)
        if controller and self.gizmo is None:
            self._add_gizmo()
        elif not controller and self.gizmo is not None:
            self.gizmo.remove()
            self.gizmo = None
            if self.wrist_gizmo is not None:
                self.wrist_gizmo.remove()
                self.wrist_gizmo = None
            self.dragging = False

    WRIST_GIZMO_OFFSET_M = (0.0, 0.0, 0.14)
    """Where the wrist gizmo (rotation rings) floats relative to the handle [m]."""

    def _add_gizmo(self) -> None:
        from haptic.inputs import wxyz_to_rpy

        s = self.owner.session
        home = s.grip_home_m
        lim = tuple((float(h - 0.4), float(h + 0.4)) for h in home)
        self._rpy = (0.0, 0.0, 0.0)
        self._pos = None
        giz = self.client.scene.add_transform_controls(
            "/operator/hand_gizmo",
            scale=0.25,
            disable_rotations=True,
            disable_sliders=True,  # axis arrows only: a drag moves the hand along one axis
            translation_limits=lim,
            position=tuple(s.handle_pos_m()),
            depth_test=False,
        )
        # The wrist: rotation rings only, beside the handle; they turn the hand's roll/pitch/yaw.
        wrist = self.client.scene.add_transform_controls(
            "/operator/wrist_gizmo",
            scale=0.12,
            disable_axes=True,
            disable_sliders=True,
            position=tuple(np.add(s.handle_pos_m(), self.WRIST_GIZMO_OFFSET_M)),
            depth_test=False,
        )

        def drag(phase: str) -> bool:
            """Start/end bookkeeping of a drag; returns whether the hand keeps holding."""
            if phase == "start":
                self.dragging = True
                s.run_script(None)
            self.owner.drag_updates += 1
            if phase == "end":
                self.dragging = False
                return bool(self.hold.value)
            return True

        def target() -> np.ndarray:
            pos = self._pos if self._pos is not None else s.handle_pos_m()
            return np.array(tuple(pos) + tuple(self._rpy), dtype=float)

        @giz.on_update
        def _(event) -> None:
            if not self.is_controller():
                return
            self._pos = tuple(float(v) for v in event.target.position)
            holding = drag(getattr(event, "phase", "update"))
            s.hand_target_m = target() if holding else None
            if not holding:
                self._pos = None

        @wrist.on_update
        def _(event) -> None:
            if not self.is_controller():
                return
            self._rpy = wxyz_to_rpy(event.target.wxyz)
            holding = drag(getattr(event, "phase", "update"))
            s.hand_target_m = target() if holding else None
            if not holding:
                self._rpy = (0.0, 0.0, 0.0)

        self.gizmo = giz
        self.wrist_gizmo = wrist


#: The safety net's levels in words (``controllers.passivity``).
_NET_WORDS = ("compensator", "PD", "motors off")


def _net_line(levels, mode: str) -> str:
    """The page's safety-net readout: one line (a level below the mode's own in bold), or nothing
    without a net (mode none)."""
    if levels is None or mode == "none":
        return ""
    floor = 0 if mode == "pd_sm" else 1
    parts = []
    for ax, v in zip("xyz", levels):
        lv = min(max(int(v), 0), 2)
        parts.append(f"{ax} **{_NET_WORDS[lv]}** (fell back)" if lv > floor else f"{ax} {_NET_WORDS[lv]}")
    return "safety net: " + " · ".join(parts) + "  \n"


class ViewerServer:
    """The viser page around a running :class:`Session`.

    Args:
        session: the session (its physics thread is started by :meth:`start`).
        host: bind address; only loopback unless ``allow_remote``.
        port: TCP port; 0 picks a free one (see :attr:`port`).
        fps: render rate of the page [Hz] (30-60).
        save_path: where "Recording" writes (.rrd); recording starts at once when ``record_now``.
        allow_remote: permit a non-loopback ``host`` (``haptic serve --host``). Beyond loopback every
            websocket must then present ``token`` in its path (the page URL in :attr:`url` carries
            it); any other connection is closed before the server sends it anything.
        token: the access token beyond loopback (default: 24 random URL-safe characters).
    """

    _client_ui = _ClientUi
    """The per-client controls class (the device page has its own)."""

    def __init__(self, session: "Session | SessionProcess", *, host: str = "127.0.0.1", port: int = 8080, fps: float = 30.0,
                 save_path: str | Path | None = None, record_now: bool = False, allow_remote: bool = False,
                 token: str | None = None) -> None:
        if not allow_remote and not is_loopback(host):
            raise ValueError(f"refusing to bind {host!r}: not a loopback address (pass it with --host to allow)")
        import secrets

        import viser

        self.token: str | None = None if is_loopback(host) else (token or secrets.token_urlsafe(18))
        """Access token of a server bound beyond loopback (None on loopback)."""
        self.rejected_clients = 0
        """Websocket connections closed for a missing or wrong token."""
        self._rejected: set[int] = set()

        self.session = session
        self.fps = float(fps)
        self.save_path = Path(save_path) if save_path else None
        self.recorded: tuple[int, int] | None = None
        """(rows written, rows lost) of the recording :meth:`close` closed, else None."""
        self.recorder: Recorder | None = None
        self.controller_id: int | None = None
        self.drag_updates = 0
        self.frames = 0
        self.frame_cost_s = 0.0
        self.last_action = ""
        self.live_plots = True
        """Send the uPlot windows each frame (off: plots freeze; the scene still updates)."""
        self.live_trails = True
        """Send the trajectory and force-space trails each frame."""
        self._uis: dict[int, _ClientUi] = {}
        self._order: list[int] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._paused_label = False

        if self.token is None:
            self.server = viser.ViserServer(host=host, port=port, label="haptic serve", verbose=False)
        else:
            # viser prints a panel with a tokenless http://localhost URL even with verbose=False: beyond
            # loopback that is the wrong address and does not work; haptic serve prints the real one
            import contextlib
            import io

            with contextlib.redirect_stdout(io.StringIO()):
                self.server = viser.ViserServer(host=host, port=port, label="haptic serve", verbose=False)
        self.port = self.server.get_port()
        self.host = host
        shown = host
        if host in ("0.0.0.0", "::", ""):
            # bound to every interface: show the address other machines reach, not a loopback one
            import socket

            try:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                    probe.connect(("192.0.2.1", 9))  # TEST-NET-1: no packet leaves, the route picks the interface
                    shown = probe.getsockname()[0]
            except OSError:
                shown = socket.gethostname()
        netloc = f"[{shown}]:{self.port}" if ":" in shown else f"{shown}:{self.port}"
        self.url = f"http://{netloc}/"
        """The page's address (with the token beyond loopback)."""
        if self.token is not None:
            # viser's page opens its websocket at the URL given by ``?websocket=``; the token is
            # that websocket's path, the only part of the request viser 1.1.1 lets us see.
            self.url = f"http://{netloc}/?websocket=ws://{netloc}/{self.token}"
            self._require_token(self.token)
        self._build_scene()
        self._build_shared_gui()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        if record_now:
            self.toggle_recording()

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        import mujoco

        from haptic.assets import load_model

        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_grid("/grid", width=3.0, height=3.0, position=(0.3, 0.3, -0.5), cell_size=0.1)
        self.server.initial_camera.position = (1.75, -1.75, 0.95)
        self.server.initial_camera.look_at = (0.5, 0.15, -0.2)
        s = self.session
        model = s.sim.model
        bilateral = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "slave/base") >= 0
        self.bilateral = bilateral
        if bilateral:
            # One scene holds both devices: the master 1:1, the slave (its own bodies) magnified.
            self.master_vis = add_model(sc, model, s.sim.data, "/master",
                                        body_filter=lambda n: not n.startswith("slave/"),
                                        geom_filter=lambda n: n not in ("wall", "sample"))
            self.slave_model, self.slave_data = model, s.sim.data
            base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "slave/base")
            slave_filter = lambda n: n.startswith("slave/")  # noqa: E731
            joints = [f"slave/{n}_flexure" for n in ("x", "y", "z")]
            from haptic.bilateral import SlaveEnvironment

            self.environment = SlaveEnvironment.from_model(model)
        else:
            self.master_vis = add_model(sc, model, s.sim.data, "/master")
            # Slave: device model, posed kinematically from x_s = alpha_p x_m.
            self.slave_model = load_model("slave.xml")
            self.slave_data = mujoco.MjData(self.slave_model)
            mujoco.mj_forward(self.slave_model, self.slave_data)
            base = mujoco.mj_name2id(self.slave_model, mujoco.mjtObj.mjOBJ_BODY, "base")
            slave_filter = None
            joints = ["x", "y", "z"]
            self.environment = None
        sc.add_label("/master/label", "master (1:1)", position=(-0.45, -0.45, 0.1))
        self.slave_home_xpos = self.slave_data.xpos.copy()
        self.slave_vis = add_model(sc, self.slave_model, self.slave_data, "/slave", position_m=SLAVE_POSITION_M,
                                   scale=SLAVE_GEOMETRY_SCALE, origin_m=self.slave_home_xpos[base].copy(),
                                   body_filter=slave_filter)
        self._slave_qadr = [int(self.slave_model.jnt_qposadr[mujoco.mj_name2id(self.slave_model, mujoco.mjtObj.mjOBJ_JOINT, n)])
                            for n in joints]
        # Left of and above the slave: the label's text runs to the right, and at the slave's own
        # position it ran under the control panel on the page's right edge.
        self.slave_label = sc.add_label("/slave_label", "", position=tuple(np.add(SLAVE_POSITION_M, (-1.3, -0.6, 0.9))))
        self.wall_node = sc.add_box("/slave/wall", color=(120, 150, 220),
                                    dimensions=(0.005, 0.3, 0.3), opacity=0.4,
                                    position=(0.0, 0.0, 0.0), visible=False)
        self.sample_node = sc.add_box("/slave/sample", color=(230, 130, 130),
                                      dimensions=(0.4, 0.4, 0.004), opacity=0.4,
                                      position=(0.0, 0.0, 0.0), visible=False)
        # Operator hand marker (everyone sees it), trails and arrows.
        self.hand_marker = sc.add_icosphere("/operator/hand", radius=0.018, color=(40, 110, 230), opacity=0.7)
        self._add_trails(sc, FORCE_SPACE_POSITION_M, "force felt (Fig. 25)")
        self.arrows = sc.add_arrows("/arrows", np.zeros((3, 2, 3)),
                                    colors=np.array([[40, 110, 230], [40, 170, 80], [240, 150, 30]], dtype=np.uint8),
                                    shaft_radius=0.006, head_radius=0.014, head_length=0.03)

    def _add_trails(self, sc, force_space_position_m, force_label: str) -> None:
        """The handle's trail and the 3-D force space (axes, cube, trail, ``force_label``)."""
        self.trail = sc.add_line_segments("/trail/handle", np.zeros((1, 2, 3)), colors=(200, 200, 200),
                                          thickness=3.0, thickness_units="screen")
        sc.add_frame("/force_space", show_axes=True, axes_length=FORCE_SPACE_HALF_M, axes_radius=0.004,
                     position=force_space_position_m)
        sc.add_box("/force_space/box", color=(180, 180, 180), dimensions=(2 * FORCE_SPACE_HALF_M,) * 3,
                   wireframe=True, opacity=0.3)
        self.force_trail = sc.add_line_segments("/force_space/trail", np.zeros((1, 2, 3)), colors=(220, 60, 60),
                                                thickness=3.0, thickness_units="screen")
        self._force_label_text = force_label
        self.force_label = sc.add_label("/force_space/label", force_label,
                                        position=(-FORCE_SPACE_HALF_M, -FORCE_SPACE_HALF_M, -FORCE_SPACE_HALF_M))

    def _show_trails(self, p: np.ndarray, f: np.ndarray) -> None:
        """Trail through the handle positions ``p`` (N, 3) [m], coloured by |f|, and the forces ``f``
        (N, 3) [N] in the force space, auto-scaled so the window's peak fills the cube."""
        c = _color_by_force(np.linalg.norm(f[1:], axis=1))
        self.trail.points = np.stack([p[:-1], p[1:]], axis=1).astype(np.float32)
        self.trail.colors = np.stack([c, c], axis=1)
        peak = max(float(np.abs(f).max()), 1e-3)
        fs = f * (FORCE_SPACE_HALF_M / peak)
        self.force_trail.points = np.stack([fs[:-1], fs[1:]], axis=1).astype(np.float32)
        self.force_label.text = f"{self._force_label_text}: cube edge = +-{peak:.3g} N"

    def _build_shared_gui(self) -> None:
        gui = self.server.gui
        self.readout = gui.add_markdown("starting…", order=2)
        self._add_live_plots("Velocity vs reference (Figs. 10-19)", "F_sys vs F_in (Figs. 20-23)",
                             "Force felt per axis (0.01 N perception threshold)")

    def _add_live_plots(self, velocity_title: str, force_title: str, felt_title: str) -> None:
        self.plots = LivePlots(self.server.gui, velocity_title=velocity_title, force_title=force_title,
                               felt_title=felt_title)
        self.plot_axis = self.plots.axis
        self.plot_v, self.plot_f, self.plot_felt, self.plot_s = self.plots.v, self.plots.f, self.plots.felt, self.plots.s

    # ------------------------------------------------------------------ roles
    def _require_token(self, token: str) -> None:
        """Close every websocket whose path is not ``/<token>`` before anything is sent to it, and
        drop whatever such a client sent before the close (viser internals, checked on 1.1.1)."""
        import hmac

        ws = getattr(self.server, "_websock_server", None)
        if not all(hasattr(ws, n) for n in ("_live_connections", "_handle_incoming_message", "on_client_connect")):
            import viser

            # fail closed: without these internals no token would be checked
            raise RuntimeError(f"viser {viser.__version__} lacks the internals the token check uses (tested on "
                               f"viser 1.1.1, the version pyproject pins); serve on loopback or install viser==1.1.1")
        expected = "/" + token

        async def check(conn) -> None:
            live = ws._live_connections.get(conn.client_id)
            request = getattr(live, "request", None)
            path = str(getattr(request, "path", "")).split("?", 1)[0].rstrip("/")
            if hmac.compare_digest(path.encode(), expected.encode()):
                return
            self._rejected.add(conn.client_id)
            self.rejected_clients += 1
            if live is not None:
                await live.close(4401, "haptic serve: this server needs its token (see the URL it printed)")

        # runs before viser starts sending the scene to the new connection
        ws.on_client_connect(check)
        handle = ws._handle_incoming_message

        async def guarded(client_id, message) -> None:
            if client_id in self._rejected:
                return  # a rejected client's messages never reach a GUI callback
            await handle(client_id, message)

        ws._handle_incoming_message = guarded

    def _on_connect(self, client) -> None:
        if client.client_id in self._rejected:
            return  # closed for a wrong token: no controls, no role
        ui = self._client_ui(self, client)
        with self._lock:
            self._uis[client.client_id] = ui
            self._order.append(client.client_id)
            if self.controller_id is None:
                self.controller_id = client.client_id
        self._refresh_roles()

    def _on_disconnect(self, client) -> None:
        with self._lock:
            self._uis.pop(client.client_id, None)
            if client.client_id in self._order:
                self._order.remove(client.client_id)
            was_controller = self.controller_id == client.client_id
            if was_controller:
                # Let go at once: a client gone mid-drag must leave zero operator force.
                self.session.hand_target_m = None
                if self.session.script is None:
                    pass
                self.controller_id = self._order[0] if self._order else None
        if was_controller:
            self._refresh_roles()

    def give_control(self, client_id: int) -> None:
        """Hand control to ``client_id`` if nobody holds it."""
        with self._lock:
            if self.controller_id is None and client_id in self._uis:
                self.controller_id = client_id
        self._refresh_roles()

    def _refresh_roles(self) -> None:
        with self._lock:
            uis = list(self._uis.values())
            cid = self.controller_id
        name = f"client {cid}" if cid is not None else None
        for ui in uis:
            ui.set_role(ui.client.client_id == cid, name)

    def client_roles(self) -> dict[int, str]:
        """client id -> ``"controller"`` or ``"spectator"``."""
        with self._lock:
            return {i: ("controller" if i == self.controller_id else "spectator") for i in self._order}

    # ------------------------------------------------------------------ actions
    def toggle_pause(self) -> None:
        self.session.paused = not self.session.paused

    def on_config(self, cfg: SessionConfig) -> None:
        rec = self.recorder
        if rec is not None:
            rec.log_params(cfg.summary())

    def toggle_recording(self) -> None:
        """Start or stop the rerun recording of every physics step."""
        self._toggle_recorder("serve", SIGNALS_RING, self.session.config.summary)

    def _toggle_recorder(self, tag: str, signals: dict, params) -> None:
        """Start (``haptic-<tag>-<time>.rrd`` unless ``save_path``) or stop the recording of the ring."""
        s = self.session
        if self.recorder is None:
            path = self.save_path or Path(time.strftime(f"haptic-{tag}-%Y%m%d-%H%M%S.rrd"))
            self.recorder = Recorder(path, signals, ring=s.ring, params=params(),
                                     recording_id=f"{tag}-{int(time.time())}")
            s.recorder = self.recorder
        else:
            rec, self.recorder = self.recorder, None
            s.recorder = None
            threading.Thread(target=rec.close, name="recorder-close", daemon=True).start()

    # ------------------------------------------------------------------ render loop
    def start(self) -> None:
        """Start the physics thread and the render thread."""
        self.session.start()
        self._thread = threading.Thread(target=self._render_loop, name="viewer-render", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop rendering and physics, close the recording (flushing it) and the server."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.session.stop()
        if self.recorder is not None:
            rec, self.recorder = self.recorder, None
            self.session.recorder = None
            rec.close()
            self.recorded = (rec.samples_written, rec.samples_lost)
        self.server.stop()

    def _render_loop(self) -> None:
        period = 1.0 / self.fps
        nxt = time.perf_counter()
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self.render_once()
            except Exception as exc:  # noqa: BLE001 - a bad frame must not kill the viewer
                self.readout.content = f"render error: {exc!r}"
            self.frame_cost_s = time.perf_counter() - t0
            self.frames += 1
            nxt += period
            delay = nxt - time.perf_counter()
            if delay < 0:
                nxt = time.perf_counter()
                delay = 0.0
            self._stop.wait(delay)

    def render_once(self) -> None:
        """One frame: poses, trails, arrows, plots, readouts."""
        s = self.session
        cfg = s.config
        n_plot = int(PLOT_WINDOW_S / s.dt_s)
        t, rows = s.ring.latest(max(n_plot, int(TRAIL_S / s.dt_s)))
        if t.shape[0] < 2:
            return
        last = rows[-1]
        q = last[col("x_m")]
        grip = s.grip_home_m + q
        ax = self.plots.axis_index()
        with self.server.atomic():
            s.refresh_kinematics()
            self.master_vis.update(s.sim.data)
            # Slave: displayed with a motion gain so it moves like the master on screen.
            gain = 1.0 / (SLAVE_GEOMETRY_SCALE * cfg.position_scale)
            sd = self.slave_data
            if not self.bilateral:  # kinematic slave: x_s = alpha_p x_m
                for i, a in enumerate(self._slave_qadr):
                    sd.qpos[a] = cfg.position_scale * q[i]
                import mujoco

                mujoco.mj_kinematics(self.slave_model, sd)
            self.slave_vis.update(sd, motion_gain=gain, home_xpos=self.slave_home_xpos)
            xs = [sd.qpos[a] for a in self._slave_qadr]
            self.slave_label.text = (f"slave x{SLAVE_GEOMETRY_SCALE:g} size, motion x{SLAVE_GEOMETRY_SCALE * gain:g}; "
                                     f"x_s = ({1e6 * xs[0]:+.1f}, {1e6 * xs[1]:+.1f}, {1e6 * xs[2]:+.1f}) um")
            env_on = cfg.wall_enabled
            self.wall_node.visible = env_on
            k = SLAVE_GEOMETRY_SCALE * gain
            env_on = env_on and self.environment is not None  # the master-only backend has no slave
            self.wall_node.visible = env_on
            if env_on:
                self.wall_node.position = (k * self.environment.wall_pos_x_m, 0.0, 0.0)
                self.sample_node.position = (0.0, 0.0, k * self.environment.sample_surface_z_m - 0.002)
            self.sample_node.visible = env_on
            hand = s.grip_home_m + last[col("x_d")]
            self.hand_marker.position = tuple(hand)
            # Trail of the handle (Fig. 24), coloured by |F_felt|.
            nt = min(t.shape[0], int(TRAIL_S / s.dt_s))
            step = max(1, nt // TRAIL_POINTS)
            tr = rows[-nt::step]
            p = s.grip_home_m + tr[:, col("x_m")]
            if p.shape[0] >= 2 and self.live_trails:
                # Force space (Fig. 25): auto scale so the window's peak fills the cube.
                self._show_trails(p, tr[:, col("f_o")])
            # Arrows at the grip: operator force, scaled environment force (on the hand), compensation.
            pts = np.zeros((3, 2, 3))
            pts[:, 0] = grip
            pts[0, 1] = grip + arrow_length_m(last[col("f_o")])
            pts[1, 1] = grip + arrow_length_m(-last[col("f_rm")])
            pts[2, 1] = grip + arrow_length_m(last[col("f_comp")])
            self.arrows.points = pts.astype(np.float32)
            # Gizmos follow the handle while nobody drags them.
            for ui in list(self._uis.values()):
                if ui.gizmo is not None and not ui.dragging and s.hand_target_m is None:
                    ui.gizmo.position = tuple(grip)
                    if ui.wrist_gizmo is not None:
                        ui.wrist_gizmo.position = tuple(np.add(grip, ui.WRIST_GIZMO_OFFSET_M))
            # Plots: the last PLOT_WINDOW_S, min/max-decimated so chattering stays visible.
            self.readout.content = self._readout(rows, n_plot)
            if self.live_plots:
                self.plots.update(t, rows, n_plot, col, ax)

    def _readout(self, rows: np.ndarray, n_plot: int) -> str:
        s, st, cfg = self.session, self.session.stats, self.session.config
        felt = np.abs(rows[-n_plot:, col("f_o")]).max(axis=0)
        rec = f"on -> `{self.recorder.path}`" if self.recorder else "off"
        state = "paused" if s.paused else (s.script or ("hand" if s.hand_target_m is not None else "released"))
        prio = getattr(s, "priority", "thread")
        hint = ""
        if state == "released" and not s.paused:
            # At rest nothing moves: say what to do.
            hint = "*At rest: drag the arrows at the handle, or press **Run spiral** or **Square pulses**.*  \n"
        return (
            hint +
            f"**{_MODE_LABELS[cfg.mode]}** · operator: {state} · physics: {prio}  \n"
            f"real-time factor **{st.rtf:.3f}** · missed deadlines {st.missed + st.skipped} / {st.steps} "
            f"({100 * st.miss_fraction:.3f} %) · max late {1e3 * st.max_late_s:.1f} ms  \n"
            f"max force felt (5 s) x {felt[0]:.3f} · y {felt[1]:.3f} · z {felt[2]:.3f} N  \n"
            + _net_line(getattr(s, "net_levels", None), cfg.mode) +
            f"viewer {self.fps:.0f} Hz, {1e3 * self.frame_cost_s:.1f} ms/frame · clients {len(self._order)} · "
            f"recording {rec}"
        )
