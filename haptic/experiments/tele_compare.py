"""``python -m haptic.experiments.tele_compare``: the slave's two UDP checks (docs/teleoperation.md), each printed by one command.

* (a) ``python -m haptic.experiments.tele_compare --delay-ms 0 10``: for each round-trip delay, the contact run
  (``haptic contact``'s ``run_contact``) with ``haptic slave --delay-ms D`` in another process
  (lockstep by default, ``--realtime`` for the slave's own clock) against the in-process channel
  model with the same parameters (``round_trip(D)``), every figure side by side with its relative
  difference. Exits 1 when a figure differs by more than ``--tolerance`` (default 10 %).
* (b) ``python -m haptic.experiments.tele_compare --kill-at-tick 9000``: the same run with the slave process
  killed (SIGKILL) at that master tick; prints when and how the master's applied motor force went
  to zero and the fault that ended the run. Exits 1 (the run ended on a slave link fault) when the
  force was zero within one TTL of the slave's last message, 3 when it was not.

It starts its own ``haptic slave --port 0`` processes and sends only to 127.0.0.1.
"""

from __future__ import annotations

import argparse
import math
import re
import subprocess
import sys
import time

import numpy as np

__all__ = ["main"]

FIGURES = (("k_felt_n_per_m", "k_felt [N/m]"), ("force_error_rms_n", "e_f rms [N]"),
           ("slave_tracking_rms_m", "e_x rms [m]"), ("max_operator_force_n", "max F_o [N]"),
           ("max_slave_force_n", "max F_r [N]"), ("hold_force_p2p_n", "hold p-p [N]"),
           ("limit_cycle_free", "limit-cycle-free"))


def _slave(*args: str):
    p = subprocess.Popen([sys.executable, "-m", "haptic", "slave", "--port", "0", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    m = re.search(r"udp://127\.0\.0\.1:(\d+)", line)
    if m is None:
        p.kill()
        raise RuntimeError(f"haptic slave did not start: {line!r} {p.stderr.read()}")
    return p, int(m.group(1))


def _stop(p) -> None:
    if p.poll() is None:
        p.terminate()
    try:
        p.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()


def _capture_links() -> list:
    """Keep the ``UdpLink`` of every ``udp_slave`` call (for its statistics after the run)."""
    from haptic.tele import udp

    links: list = []
    if getattr(udp.udp_slave, "_captures", None) is not None:
        return udp.udp_slave._captures
    orig = udp.udp_slave

    def wrapped(*a, **kw):
        tele, guard = orig(*a, **kw)
        links.append(tele.link)
        return tele, guard

    wrapped._captures = links
    udp.udp_slave = wrapped
    return links


def _compare(args) -> int:
    from haptic.experiments.contact import run_contact
    from haptic.tele.channel import round_trip

    links = _capture_links()

    worst = 0.0
    mode_words = "its own 2.5 kHz clock" if args.realtime else "lockstep"
    print(f"contact, {args.env}, {args.mode}, {args.architecture}: haptic slave in another process ({mode_words}) "
          "against the in-process channel model")
    print(f"{'delay':>7} {'figure':<17} {'in process':>14} {'across UDP':>14} {'rel. diff':>10}")
    for d in args.delay_ms:
        extra = [] if args.realtime else ["--lockstep"]
        p, port = _slave(*extra, "--delay-ms", repr(d), "--loss", repr(args.loss), "--seed", str(args.seed))
        try:
            t0 = time.perf_counter()
            udp = run_contact(args.mode, args.env, architecture=args.architecture,
                              slave_url=f"udp://127.0.0.1:{port}?ttl_ms={args.ttl_ms:g}")
            wall = time.perf_counter() - t0
        finally:
            _stop(p)
        inp = run_contact(args.mode, args.env, architecture=args.architecture,
                          channel=round_trip(d, args.loss, seed=args.seed))
        for key, label in FIGURES:
            a, b = inp[key], udp[key]
            if isinstance(a, bool):
                rel = 0.0 if a == b else math.inf
                sa, sb, sr = ("yes" if a else "NO"), ("yes" if b else "NO"), ("same" if a == b else "DIFFERS")
            else:
                rel = abs(b - a) / abs(a) if a else (0.0 if b == a else math.inf)
                sa, sb, sr = f"{a:14.6g}", f"{b:14.6g}", ("0 (identical)" if b == a else f"{100 * rel:8.3f} %")
            if key in args.judge:
                worst = max(worst, rel)
            print(f"{d:5g} ms {label:<17} {sa:>14} {sb:>14} {sr:>10}")
        st = links[-1].stats() if links else {}
        print(f"{'':8}(UDP run: {wall:.1f} s wall for {20001 * 4e-4:.1f} s; master ticks late by more than a period: "
              f"{st.get('late_ticks', 0)} (resyncs {st.get('resyncs', 0)}), DOWN retransmits {st.get('retransmits', 0)}, UP datagrams {st.get('rx_ups', 0)})")
    ok = worst <= args.tolerance
    print(f"largest relative difference of {', '.join(args.judge)}: {100 * worst:.3f} % "
          f"({'within' if ok else 'BEYOND'} {100 * args.tolerance:g} %)")
    return 0 if ok else 1


def _kill(args) -> int:
    from haptic.experiments.contact import run_contact
    from haptic.tele.link import LinkDown
    from haptic.tele.udp import LinkGuard, UdpLink

    p, port = _slave(*([] if args.realtime else ["--lockstep"]))
    orig_step, orig_init = UdpLink.step, LinkGuard.__init__
    guards: list = []
    killed: dict = {}

    def step(self, k):
        if k == args.kill_at_tick and p.poll() is None:
            p.kill()
            p.wait()
            killed["t"] = time.monotonic()
        return orig_step(self, k)

    def init(self, master, link):
        guards.append(self)
        orig_init(self, master, link)

    UdpLink.step, LinkGuard.__init__ = step, init
    logs: list = []
    try:
        run_contact(args.mode, args.env, architecture=args.architecture, on_log=logs.append,
                    slave_url=f"udp://127.0.0.1:{port}?ttl_ms={args.ttl_ms:g}")
        print("the run completed: the slave was not killed (is --kill-at-tick beyond the run?)")
        return 3
    except LinkDown as exc:
        fault = str(exc)
    finally:
        UdpLink.step, LinkGuard.__init__ = orig_step, orig_init
        _stop(p)
    log, g = logs[0], guards[-1]
    f = log.f_act
    n = log.n_ticks
    k = args.kill_at_tick
    before = np.abs(f[max(k - 1, 0), :3]).max()
    print(f"contact, {args.env}, {args.mode}: haptic slave ({'real time' if args.realtime else 'lockstep'}) killed "
          f"(SIGKILL) at master tick {k} ({k * log.dt_s:.3f} s), TTL {args.ttl_ms:g} ms")
    print(f"  slave force at the kill F_r = {log.f_r[k - 1, 0] * 1e3:.4f} mN (in contact: "
          f"{'yes' if log.f_r[k - 1, 0] != 0 else 'no'}); master applied motor force |F| {before:.3f} N")
    print(f"  ticks recorded {n}: the last (tick {n - 1}) applied {np.abs(f[-1]).max():.3g} N on every axis")
    kill_to_zero = g.zeroed_at_s - killed["t"]
    print(f"  motors off {g.zeroed_after_s * 1e3:.1f} ms after the slave's last message, {kill_to_zero * 1e3:.1f} ms "
          f"after the kill (TTL {args.ttl_ms:g} ms)")
    print(f"  the run ended: {fault}")
    ok = np.all(f[-1] == 0.0) and g.zeroed_after_s <= args.ttl_ms * 1e-3
    print("zero force within one TTL: " + ("yes" if ok else "NO"))
    return 1 if ok else 3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m haptic.experiments.tele_compare", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--delay-ms", type=float, nargs="+", default=[0.0, 10.0], help="round-trip delays [ms]")
    ap.add_argument("--loss", type=float, default=0.0, help="loss per message and direction, 0 to 1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--env", default="wall", choices=("wall", "sample"))
    ap.add_argument("--mode", default="pd_sm", choices=("none", "pd", "pd_sm"))
    ap.add_argument("--architecture", default="position-force")
    ap.add_argument("--realtime", action="store_true", help="the slave on its own clock instead of lockstep")
    ap.add_argument("--ttl-ms", type=float, default=250.0)
    ap.add_argument("--tolerance", type=float, default=0.10, help="largest relative difference allowed (0.10: 10 %%)")
    ap.add_argument("--judge", nargs="+", default=[k for k, _ in FIGURES],
                    help="the figures the tolerance applies to (default all)")
    ap.add_argument("--kill-at-tick", type=int, default=None, help="must-show (b): kill the slave at this master tick")
    args = ap.parse_args(argv)
    if args.kill_at_tick is not None:
        return _kill(args)
    return _compare(args)


if __name__ == "__main__":
    sys.exit(main())
