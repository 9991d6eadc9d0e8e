"""``haptic flood-check URL``: does a device keep its session's STATE stream while it is flooded?

A live session is opened to the device (``UdpBackend``, unpowered COMMANDs every millisecond, as
a host holds a session); for ``--baseline-s`` nothing else happens, then a second process sends
wrong-token COMMANDs at ``--rate`` datagrams per second for ``--duration-s`` from a socket of its
own (the flood of docs/protocol.md "Floods"). For each phase it prints the largest gap between
consecutive STATEs two ways:

* **device gap**: the difference of the header's ``t_send_us`` (the device's clock when it sent
  them) of consecutive STATEs, sequence gaps counted as lost: the device's own stream, whatever
  the host's scheduling;
* **arrival gap**: when this process saw them (includes the measuring host's own scheduling).

The verdict (exit 0 / 1) is on the device gap during the flood against ``--bound-ms`` (20 ms:
issue "no blind 100 ms"). On a machine where flooder, device and host share two cores, the
device's and the host's loops need ``SCHED_FIFO`` (``haptic device-emulator --rt-priority N``,
here ``--rt-priority N``), as a device's firmware loop and a real-time host would have; the
baseline row shows what the machine does without any flood.

The flood is sent only to a loopback device unless ``--allow-remote`` is given (never flood a
device on a shared network by accident).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time

import numpy as np

__all__ = ["FLOODER", "measure_phase", "run_flood_check", "register"]

#: The flooding process: wrong-token powered COMMANDs at a paced rate; prints what it sent per second.
FLOODER = r"""
import socket, sys, time
from haptic.drivers import protocol as proto
host, port, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
data = proto.encode_command(1, 0, (5.0, 0, 0, 0, 0, 0), ttl_us=50_000, powered=True, session=0x0BADF00D)
n = 0
t0 = time.monotonic()
end = t0 + seconds
chunk = 100
while True:
    now = time.monotonic()
    if now >= end:
        break
    ahead = n - rate * (now - t0)
    if ahead > 0:
        time.sleep(min(ahead / rate, 0.001))
        continue
    for _ in range(chunk):
        try:
            s.sendto(data, (host, port))
        except OSError:
            pass
    n += chunk
print(n / (time.monotonic() - t0), flush=True)
"""


def measure_phase(backend, seconds: float) -> dict:
    """Hold the session for ``seconds`` (an unpowered COMMAND each millisecond) and time its STATEs."""
    q = backend._queue
    q.clear()
    dev_t, rx_t, seqs = [], [], []
    t_end = time.monotonic() + seconds
    next_cmd = 0.0
    while time.monotonic() < t_end:
        backend._poll(0.0005)
        while q:
            pkt, t_rx = q.popleft()
            dev_t.append(pkt.t_send_us)
            rx_t.append(t_rx)
            seqs.append(pkt.seq)
        now = time.monotonic()
        if now >= next_cmd:
            backend.write(np.zeros(6))  # disabled: unpowered, keeps the session alive
            next_cmd = now + 1e-3
        if backend.fault()[1]:
            break
    dev = np.diff(np.asarray(dev_t, dtype=float)) * 1e-6
    rx = np.diff(np.asarray(rx_t, dtype=float))
    sq = np.diff(np.asarray(seqs, dtype=np.int64))
    return {
        "seconds": seconds,
        "states": len(seqs),
        "lost": int(np.clip(sq - 1, 0, None).sum()) if len(sq) else 0,
        "device_gap_max_s": float(dev.max()) if len(dev) else math.inf,
        "device_gap_p999_s": float(np.quantile(dev, 0.999)) if len(dev) else math.inf,
        "arrival_gap_max_s": float(rx.max()) if len(rx) else math.inf,
        "fault": backend.fault()[1],
    }


def run_flood_check(url: str, *, rate_hz: float = 78_000.0, duration_s: float = 60.0, baseline_s: float = 10.0,
                    bound_s: float = 0.020, key_file: str | None = None, rt_priority: int | None = None,
                    allow_remote: bool = False, out=sys.stdout) -> tuple[int, dict]:
    """The check of the module docstring; returns (exit status, JSON-ready record)."""
    from haptic.drivers.protocol import load_key
    from haptic.drivers.udp import UdpBackend, _is_loopback, parse_udp_url

    host, port = parse_udp_url(url)
    import socket

    addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0][4][0]
    if not _is_loopback(addr) and not allow_remote:
        raise ValueError(f"{url}: flooding a device beyond loopback ({addr}) needs --allow-remote")
    key = load_key(key_file) if key_file else None
    old = None
    if rt_priority is not None:
        try:
            old = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(rt_priority)))
        except (OSError, AttributeError) as exc:
            print(f"flood-check: SCHED_FIFO {rt_priority} refused ({exc}); measuring at normal priority", file=out)
            old = None
    # a measuring host that comes late to its own poll must not end the session it measures
    be = UdpBackend(host, port, key=key, link_timeout_s=1.0, max_lag_s=1.0, late_fault_after=1 << 30)
    be.wait_for_new = True
    be.max_backlog = 1 << 30
    record: dict = {"url": url, "rate_hz": rate_hz, "bound_s": bound_s, "rt_priority": rt_priority}
    try:
        be.open()
        if be.lockstep:
            raise ValueError(f"{url} is a lockstep device: it sends a STATE only when asked; flood-check needs "
                             "a free-running one (haptic device-emulator without --lockstep)")
        record["baseline"] = measure_phase(be, baseline_s) if baseline_s > 0 else None
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
        flood = subprocess.Popen([sys.executable, "-c", FLOODER, addr, str(port), repr(rate_hz), repr(duration_s)],
                                 env=env, stdout=subprocess.PIPE, text=True)
        try:
            time.sleep(0.2)
            record["flood"] = measure_phase(be, max(0.0, duration_s - 0.4))
            sent = flood.communicate(timeout=duration_s + 30)[0].strip()
        finally:
            if flood.poll() is None:
                flood.kill()
                flood.wait()
        record["flood"]["sent_per_s"] = float(sent) if sent else 0.0
        record["host"] = {k: be.counters[k] for k in ("rx_states", "lost", "foreign", "corrupt")}
    finally:
        be.close()
        if old is not None:
            os.sched_setscheduler(0, old[0], old[1])
    rows = [("no flood", record["baseline"]), (f"flood {record['flood']['sent_per_s'] / 1e3:.0f}k/s", record["flood"])]
    print(f"{'phase':14s} {'s':>5s} {'STATEs':>7s} {'lost':>5s} {'device gap max':>15s} {'p99.9':>8s} "
          f"{'arrival gap max':>16s}", file=out)
    for name, r in rows:
        if r is None:
            continue
        print(f"{name:14s} {r['seconds']:5.1f} {r['states']:7d} {r['lost']:5d} {r['device_gap_max_s'] * 1e3:12.1f} ms "
              f"{r['device_gap_p999_s'] * 1e3:5.1f} ms {r['arrival_gap_max_s'] * 1e3:13.1f} ms", file=out)
    f = record["flood"]
    ok = f["device_gap_max_s"] < bound_s and not f["fault"]
    record["passed"] = ok
    print(f"flood-check: {'PASS' if ok else 'FAIL'}: largest device STATE gap during the flood "
          f"{f['device_gap_max_s'] * 1e3:.1f} ms against {bound_s * 1e3:g} ms"
          + (f" (fault: {f['fault']})" if f["fault"] else ""), file=out)
    return (0 if ok else 1), record


def _cmd(args: argparse.Namespace) -> int:
    from haptic.cliutil import check_output_file, write_json

    check_output_file("--json", args.json)
    if not (math.isfinite(args.baseline_s) and args.baseline_s >= 0):
        raise ValueError(f"--baseline-s must be finite and >= 0, got {args.baseline_s!r}")
    rc, rec = run_flood_check(args.url, rate_hz=args.rate, duration_s=args.duration_s, baseline_s=args.baseline_s,
                              bound_s=args.bound_ms * 1e-3, key_file=args.key_file, rt_priority=args.rt_priority,
                              allow_remote=args.allow_remote)
    if args.json:
        write_json(args.json, rec)
    return rc


def register(sub) -> None:
    """Add ``haptic flood-check``."""
    from haptic.cliutil import (
        ArgumentDefaultsRawFormatter,
        add_json_option,
        help_text,
        positive_float,
        rt_priority,
    )

    p = sub.add_parser("flood-check", help="flood a free-running device and time its session's STATE stream",
                       description=help_text(__doc__), formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("url", help="udp://HOST:PORT of a free-running device (haptic device-emulator)")
    p.add_argument("--rate", type=positive_float, default=78_000.0, help="flood datagrams per second")
    p.add_argument("--duration-s", type=positive_float, default=60.0, help="flood length [s]")
    p.add_argument("--baseline-s", type=float, default=10.0, help="no-flood phase before it [s] (0: none)")
    p.add_argument("--bound-ms", type=positive_float, default=20.0, help="largest STATE gap that passes [ms]")
    p.add_argument("--key-file", default=None, help="the device's shared key (beyond loopback)")
    p.add_argument("--rt-priority", type=rt_priority, default=None, metavar="N",
                   help="measure under SCHED_FIFO at this priority (Linux; needs the permission)")
    p.add_argument("--allow-remote", action="store_true", help="allow flooding a device beyond loopback")
    add_json_option(p, "the record of both phases")
    p.set_defaults(func=_cmd)
