"""``haptic serve``: the browser viewer (viser) around a real-time simulated session.

Examples::

    haptic serve                          # http://127.0.0.1:8080, Ctrl-C to stop
    haptic serve --port 0                 # any free port (printed)
    haptic serve --save run.rrd           # record every 2.5 kHz step from the start
    haptic serve --bench-s 20 --bench-browser   # spiral + headless client, print RTF / misses
    haptic serve --host 0.0.0.0           # expose on the network (explicit opt-in)
    haptic serve --device udp://127.0.0.1:7700   # show and drive a device (sim://, udp://, replay://)
    haptic serve --slave udp://127.0.0.1:7710    # the slave in another process (haptic slave --port 7710)
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time

__all__ = ["register", "serve", "make_server", "BROWSER_ARGS"]


def register(subparsers) -> None:
    """Add ``haptic serve`` to the ``haptic`` command line."""
    from haptic.cliutil import ArgumentDefaultsRawFormatter, help_text

    p = subparsers.add_parser(
        "serve",
        help="browser viewer: drag the simulated joystick, watch forces, record to .rrd",
        description=help_text(__doc__),
        formatter_class=ArgumentDefaultsRawFormatter,
    )
    p.add_argument("--host", default=None,
                   help="bind address (default 127.0.0.1); anything but loopback must be given here explicitly")
    from haptic.cliutil import port, positive_float

    p.add_argument("--port", type=port, default=8080,
                   help="TCP port (0: any free port; default 8080); a busy port is an error, not moved")
    p.add_argument("--fps", type=positive_float, default=30.0, help="viewer update rate [Hz] (default 30, max 60)")
    p.add_argument("--mode", choices=("none", "pd", "pd_sm"), default="pd_sm", help="initial controller")
    p.add_argument("--backend", choices=("bilateral", "master"), default="bilateral",
                   help="bilateral: haptic.bilateral master + slave loop (default); master: the master alone "
                        "with a kinematic slave")
    p.add_argument("--friction", choices=("stiction", "smooth", "none"), default="stiction",
                   help="master friction law (default stiction)")
    p.add_argument("--save", metavar="FILE.rrd", default=None,
                   help="record the session (every physics step) to this rerun file from the start")
    p.add_argument("--bench-s", type=positive_float, default=None, metavar="SECONDS",
                   help="run the spiral for this long, print real-time statistics as JSON, exit")
    p.add_argument("--bench-script", choices=("auto", "none", "spiral", "pulses"), default="auto",
                   help="with --bench-s: what runs during the bench (auto: the spiral on the simulation, the "
                        "pulses on a device; none: only the device's own hand, e.g. device-emulator --operator spiral)")
    p.add_argument("--bench-browser", action="store_true",
                   help="with --bench-s: connect a headless chromium client (needs playwright + chromium)")
    p.add_argument("--deadline-ms", type=positive_float, default=2.0,
                   help="a step is a missed deadline when it finishes this late [ms] (default 2 = one batch)")
    p.add_argument("--device", default=None, metavar="URL",
                   help="show a device instead of the simulation: sim://, udp://host:port or replay://FILE.npz; "
                        "the control loop runs on it as haptic bilateral --device runs it (--mode none, pd or "
                        "pd_sm; the design for --design-rig NAME, by default lab-ethercat's on a free-running "
                        "device, whose commands act 1-4+ periods late, and the default design on a lockstep one)")
    from controllers.teleop import ARCHITECTURES, DEFAULT_ARCHITECTURE

    p.add_argument("--slave", default=None, metavar="udp://HOST:PORT",
                   help="the slave micromanipulator in another process (haptic slave) across UDP instead of in "
                        "the page's scene; options ?key_file=PATH (required beyond loopback), ttl_ms, "
                        "connect_timeout_ms (docs/slave-protocol.md)")
    p.add_argument("--architecture", choices=tuple(ARCHITECTURES), default=None,
                   help=f"with --slave: the bilateral architecture across the link (default {DEFAULT_ARCHITECTURE}), "
                        "designed for the round trip the slave declares")
    p.add_argument("--in-process", action="store_true",
                   help="run the physics as a thread of this process (default: its own process)")
    from haptic.rig import add_rig_arguments

    add_rig_arguments(p, design_rig="--rig's preset; with --device: lab-ethercat on a free-running device, "
                                    "the default design on a lockstep one")
    p.set_defaults(func=_cmd)


def _open_browser_client(url: str):
    """Headless chromium on ``url`` in a thread; returns (stop_event, thread)."""
    import shutil

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise FileNotFoundError("chromium not found (apt-get install chromium)")
    stop = threading.Event()

    def run() -> None:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, headless=True, args=BROWSER_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            while not stop.wait(0.2):
                pass
            browser.close()

    th = threading.Thread(target=run, name="bench-browser", daemon=True)
    th.start()
    return stop, th


#: Chromium flags for software WebGL in a headless container (shared/notes/viewer-and-recording.md).
BROWSER_ARGS = [
    "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
]


def make_server(*, host: str | None = None, port: int = 8080, fps: float = 30.0, mode: str = "pd_sm",
                friction: str = "stiction", backend: str = "bilateral", save: str | None = None,
                in_process: bool = False, deadline_ms: float = 2.0, device: str | None = None,
                rig=None, design_rig: str | None = None, slave: str | None = None,
                architecture: str | None = None):
    """Build (not start) the session and the viser server exactly as ``haptic serve`` does.

    ``host=None`` binds 127.0.0.1; an explicit host is the user's opt-in to bind it (the
    ``--host`` rule), anything else refuses non-loopback addresses. With ``device`` (a URL) the
    session is the device loop (``viewer.device_session``), already running: the device is opened
    here, so an absent device raises ``DeviceConnectionError`` before any port is bound. With
    ``slave`` (``udp://HOST:PORT``) the bilateral session's slave is ``haptic slave`` across UDP
    (``viewer.remote_slave``), reached here (``SlaveLinkError`` before any port is bound).
    """
    if slave is not None:
        if device is not None:
            raise ValueError("--slave with --device: the device page runs its compensated loop without a slave; "
                             "use haptic bilateral --device URL --slave URL for a device with a remote slave")
        if backend != "bilateral":
            raise ValueError(f"--slave with --backend {backend}: only the bilateral backend has a slave")
    elif architecture is not None:
        raise ValueError("--architecture applies to a slave across a link: give --slave udp://HOST:PORT")
    if device is not None:
        if rig is not None and not rig.ideal:
            raise ValueError("--rig with --device: a device is its own rig (--design-rig NAME runs the design for one)")
        return _make_device_server(device, host=host, port=port, fps=fps, mode=mode, save=save,
                                   in_process=in_process, deadline_ms=deadline_ms, design_rig=design_rig)
    from viewer.process import SessionProcess
    from viewer.server import ViewerServer
    from viewer.session import Session, SessionConfig

    # Bilateral: the documented Table 1 settings (free space; the environment is a checkbox).
    from haptic.rig import RIG_PRESETS

    # the default design (or the one for ``design_rig``), free space (the environment is a checkbox)
    cfg = SessionConfig(mode=mode, rig=RIG_PRESETS["ideal"] if rig is None else rig, design_rig=design_rig)
    server_cls = ViewerServer
    if in_process:
        # Finer GIL hand-over: the physics thread wakes every ~1 ms and must not wait 5 ms (the
        # default switch interval) for the render or websocket threads to yield.
        sys.setswitchinterval(5e-4)
    if slave is not None:
        from viewer.remote_server import RemoteViewerServer
        from viewer.remote_slave import RemoteSlaveSession, RemoteSlaveSessionProcess

        server_cls = RemoteViewerServer
        kw = dict(architecture=architecture, friction=friction, deadline_s=deadline_ms * 1e-3)
        session = RemoteSlaveSession(slave, cfg, **kw) if in_process else RemoteSlaveSessionProcess(slave, cfg, **kw)
        if not in_process:
            try:
                session.start()  # the worker reaches the slave: a link error before any port is bound
            except BaseException:
                session.stop()
                raise
    elif in_process:
        session = Session(cfg, friction=friction, backend=backend, deadline_s=deadline_ms * 1e-3)
    else:
        session = SessionProcess(cfg, friction=friction, backend=backend, deadline_s=deadline_ms * 1e-3)
    try:
        srv = server_cls(session, host=host or "127.0.0.1", port=port, fps=min(60.0, max(1.0, fps)),
                           save_path=save, record_now=bool(save), allow_remote=host is not None)
    except BaseException:
        session.stop()
        raise
    return session, srv


def _make_device_server(url: str, *, host, port, fps, mode, save, in_process, deadline_ms, design_rig=None):
    from viewer.device_server import DeviceViewerServer
    from viewer.device_session import DeviceConfig, DeviceSession, DeviceSessionProcess

    cfg = DeviceConfig(mode=mode, design_rig=design_rig or "auto")
    if in_process:
        sys.setswitchinterval(5e-4)
        session = DeviceSession(url, cfg, deadline_s=deadline_ms * 1e-3)
    else:
        session = DeviceSessionProcess(url, cfg, deadline_s=deadline_ms * 1e-3)
    try:
        session.start()
        srv = DeviceViewerServer(session, host=host or "127.0.0.1", port=port, fps=min(60.0, max(1.0, fps)),
                                 save_path=save, record_now=bool(save), allow_remote=host is not None)
    except BaseException:
        session.stop()
        raise
    return session, srv


def _check_host(host: str) -> None:
    """Refuse a ``--host`` that looks like an IP address and is none (``999.1.1.1``) at once: the
    resolver would otherwise ask DNS about it and wait for its timeout, saying nothing."""
    import ipaddress
    import re

    try:
        ipaddress.ip_address(host)
        return
    except ValueError:
        pass
    if re.fullmatch(r"[0-9.]+|[0-9A-Fa-f:.]*:[0-9A-Fa-f:.]*", host):
        raise ValueError(f"--host {host!r} is not an IP address (IPv4: four numbers 0..255, e.g. 127.0.0.1)")


def _check_port_free(host: str, port: int) -> None:
    """Refuse a busy TCP port (viser would silently move to the next free one)."""
    import socket

    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ValueError(f"--host {host!r}: cannot resolve it ({exc})") from None
    for family, kind, proto, _, addr in infos:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds it
            try:
                s.bind(addr)
            except OSError as exc:
                raise ValueError(f"--port {port}: {host}:{port} is busy ({exc.strerror}); stop what uses it or "
                                 "pick another port (0: any free one)") from None


def _check_args(args) -> None:
    """The argument checks of ``haptic serve``, before anything starts (one line naming the option)."""
    from haptic.cliutil import check_output_file

    if not 0 < args.fps <= 60:
        raise ValueError(f"--fps must be in (0, 60] Hz, got {args.fps!r}")
    if args.bench_browser and args.bench_s is None:
        raise ValueError("--bench-browser needs --bench-s SECONDS")
    check_output_file("--save", args.save)
    if getattr(args, "slave", None) is not None:
        from viewer.remote_slave import check_slave_url

        if args.device is not None:
            raise ValueError("--slave with --device: the device page runs its compensated loop without a slave; "
                             "use haptic bilateral --device URL --slave URL for a device with a remote slave")
        if args.backend != "bilateral":
            raise ValueError(f"--slave with --backend {args.backend}: only the bilateral backend has a slave")
        check_slave_url(args.slave)  # the URL, its key file, no unkeyed link beyond loopback: nothing sent yet
    elif getattr(args, "architecture", None) is not None:
        raise ValueError("--architecture applies to a slave across a link: give --slave udp://HOST:PORT")
    _check_host(args.host or "127.0.0.1")
    _check_port_free(args.host or "127.0.0.1", args.port)


def _rig_options(args, device) -> dict:
    """``--rig``/``--design-rig`` for the simulated session (a device is its own rig: refused there)."""
    from haptic.rig import rig_from_args

    rig = rig_from_args(args)
    if device is not None:
        if not rig.ideal:
            raise ValueError("--rig applies to the simulated session; a --device is its own rig "
                             "(--design-rig NAME runs the design for one)")
        return {"design_rig": args.design_rig}
    design_rig = args.design_rig
    if design_rig is None and not rig.ideal:
        design_rig = args.rig
    return {"rig": rig, "design_rig": design_rig}


def serve(args) -> int:
    """Run the server until Ctrl-C (or for ``--bench-s``)."""
    from haptic.drivers.types import DeviceError

    _check_args(args)

    device = getattr(args, "device", None)
    slave = getattr(args, "slave", None)
    try:
        session, srv = make_server(host=args.host, port=args.port, fps=args.fps, mode=args.mode,
                                   friction=args.friction, backend=args.backend, save=args.save,
                                   in_process=args.in_process,
                                   deadline_ms=args.deadline_ms, device=device, **_rig_options(args, device),
                                   slave=slave, architecture=getattr(args, "architecture", None))
    except (DeviceError, ValueError) as exc:
        if device is None and slave is None:  # the simulated session's errors stay as they were
            raise
        print(f"haptic serve: error: {exc}", file=sys.stderr)
        return 2
    host = srv.host
    from viewer.server import is_loopback

    if not is_loopback(host):
        print(f"haptic serve: serving on {host} (beyond loopback): only a browser opening the URL below, "
              "which carries the access token, gets the page's controls; keep it secret", file=sys.stderr)
    url = getattr(srv, "url", None) or f"http://{host}:{srv.port}/"  # the real address (token included)
    print(f"haptic serve: {url}  (Ctrl-C to stop)", flush=True)
    if device is not None:
        from haptic.experiments.bilateral_device import device_summary_line

        info = _wait_status(session, "design_rig")
        if info.get("design_rig"):
            print(f"haptic serve: {device}: " + device_summary_line(info["design_rig"], info.get("design_why", ""),
                                                                     None, {}), flush=True)
    # SIGTERM closes the recording like Ctrl-C does (a SignalInterrupt: see its docstring for why not
    # KeyboardInterrupt itself).
    from haptic.interrupts import SignalInterrupt

    prev = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(SignalInterrupt()))
    browser = None
    try:
        srv.start()
        if args.bench_s is None:
            while True:
                time.sleep(1.0)
        if args.bench_browser:
            browser = _open_browser_client(url)
            t_wait = time.time() + 30.0
            while not srv.client_roles() and time.time() < t_wait:
                time.sleep(0.2)
        time.sleep(0.5)
        script = getattr(args, "bench_script", "auto")
        if script == "auto":
            script = "pulses" if device is not None else "spiral"
        if script != "none":
            session.run_script(script)
        i0 = session.ring.count
        st = session.stats
        s0, m0, k0, w0 = st.steps, st.missed, st.skipped, time.perf_counter()
        h0 = list(st.late_hist)
        time.sleep(args.bench_s)
        st = session.stats
        steps, missed, skipped = st.steps - s0, st.missed - m0, st.skipped - k0
        hist = [a - b for a, b in zip(st.late_hist, h0)]
        wall = time.perf_counter() - w0
        report = {
            "bench_s": args.bench_s,
            "clients": len(srv.client_roles()),
            "steps": steps,
            "sim_s": round(steps * session.dt_s, 4),
            "wall_s": round(wall, 4),
            "real_time_factor": round(steps * session.dt_s / wall, 5),
            "missed_deadlines": missed,
            "skipped_steps": skipped,
            "missed_fraction_pct": round(100.0 * (missed + skipped) / max(1, steps + skipped), 4),
            "deadline_ms": args.deadline_ms,
            "max_late_ms": round(1e3 * st.max_late_s, 2),
            "late_histogram_ms": dict(zip(["<0.5", "<1", "<2", "<5", "<10", "<20", "<50", ">=50"], hist)),
            "physics_busy_pct": round(100.0 * st.busy_s / max(1e-9, st.wall_s), 1),
            "physics": getattr(session, "priority", "thread in the server process"),
            "viewer_frames": srv.frames,
            "viewer_ms_per_frame_last": round(1e3 * srv.frame_cost_s, 2),
        }
        # The force felt over the bench window (the ring's f_o: the grip F/T sensor on a device).
        n_new = min(session.ring.count - i0, session.ring.capacity)
        if n_new > 0:
            import numpy as np

            felt_cols = (session.ring.latest(n_new)[1][:, _felt_slice(device)])
            ok = np.isfinite(felt_cols).all(axis=1)
            report["felt_max_n"] = [round(float(v), 4) for v in np.abs(felt_cols[ok]).max(axis=0)] if ok.any() else None
            report["mode"] = session.config.mode
        if device is not None:
            session.request_stats()  # the command age's percentiles: computed once, after the window
            info = _wait_status(session, "device_stats")
            report["device"] = {k: info.get(k) for k in ("url", "pacing", "state", "cause", "link", "rtt_ms")}
            report["device"]["counters"] = info.get("counters", {})
            report["design_rig"] = info.get("design_rig")
            report["net"] = info.get("net")
            ds = info.get("device_stats") or {}
            report["command_age_periods"] = ({k: ds[f"cmd_age_{k}_periods"] for k in ("p50", "p99", "max")}
                                             if "cmd_age_p50_periods" in ds else None)
            report["sample_gaps"] = info.get("sample_gaps")
            print("haptic serve: " + device_summary_line(info.get("design_rig", "?"), info.get("design_why", ""),
                                                         info.get("net"), ds), file=sys.stderr, flush=True)
        if slave is not None:
            report["slave_link"] = session.link_status()
        print(json.dumps(report, indent=2), flush=True)
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        signal.signal(signal.SIGTERM, prev)
        if browser is not None:
            browser[0].set()
            browser[1].join(timeout=10.0)
        srv.close()
        if srv.save_path is not None:
            n, lost = srv.recorded or (0, 0)
            print(f"haptic serve: recording closed: {srv.save_path} ({n} steps, {lost} lost)", file=sys.stderr)


def _wait_status(session, key: str, timeout_s: float = 2.0) -> dict:
    """The device session's status once it holds ``key`` (the worker refreshes it ~10x a second)."""
    t_end = time.monotonic() + timeout_s
    info = session.status()
    while key not in info and time.monotonic() < t_end:
        time.sleep(0.02)
        info = session.status()
    return info


def _felt_slice(device) -> slice:
    """Ring columns of the force felt (x, y, z) of the simulated or the device page."""
    if device is None:
        from viewer.session import col

        return col("f_o")
    from viewer.device_session import dcol

    return dcol("f_o")


def _cmd(args) -> int:
    return serve(args)
