"""The receive path of ``haptic.drivers.udp.UdpBackend`` (a base class it inherits): poll the socket,
judge every datagram by the receive rules of ``haptic.drivers.udp``'s docstring, and count the
answers that lag."""

from __future__ import annotations

import select
import time

from haptic.drivers import protocol as proto
from haptic.drivers.types import FaultCause

__all__ = ["UdpReceiver", "REPLAY_WINDOW"]


def _now_us() -> int:
    return time.monotonic_ns() // 1000


REPLAY_WINDOW: int = 64
"""A STATE more than this many seqs behind the newest is a replay (a fault), not link reordering."""


class UdpReceiver:
    """Datagrams in, for ``UdpBackend`` (its state and counters live there: this class only holds
    the methods of the receive path)."""

    def _poll(self, timeout_s: float) -> int:
        """Receive and process every datagram waiting (waiting up to ``timeout_s`` for the first)."""
        sock = self._sock
        if self._link is not None:
            self._link.pump()
        now = time.monotonic()
        # round trips measured on a poll the host itself came late to are not the link's
        self._poll_fresh = now - self._last_poll_s <= 0.5 * min(self.max_lag_s, self.lockstep_max_lag_s)
        self._last_poll_s = now
        if timeout_s > 0.0:
            r, _, _ = select.select([sock], [], [], timeout_s)
            self._last_poll_s = time.monotonic()
            if not r:
                return 0
        n = 0
        while True:
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionError:  # ICMP port unreachable for an earlier COMMAND, now cleared
                if n > 64:
                    break
                n += 1
                continue
            except OSError:
                break
            n += 1
            self._handle(data, addr)
        return n

    def _handle(self, data: bytes, addr) -> None:
        c = self.counters
        if self._addr is not None and (addr[0], addr[1]) != self._addr:
            c["foreign"] += 1
            return
        pkt, reason = proto.decode(data, self.key)
        if pkt is None:
            c["corrupt"] += 1
            if (reason in ("nan", "flags", "status") and self._info is not None and len(data) > 3
                    and data[3] == int(proto.MsgType.STATE)):
                # it passed the CRC / MAC: the device itself sent it -- not link noise
                what = {"nan": "a non-finite position or velocity (or an infinite wrench)",
                        "flags": "reserved flag bits",
                        "status": "status bits a device may not set"}[reason]
                self._latch(FaultCause.PROTOCOL, f"{self.url}: device sent a STATE with {what}")
                return
            version = proto.peek_version(data)
            if version is not None and version != proto.PROTOCOL_VERSION and self._info is None:
                self._other_version = version
            elif self.key is not None and self._info is None:
                # a REFUSE AUTH / VERSION comes unauthenticated: read it to say why in words. Anyone
                # can forge one; it is believed only during connect and only for these two codes
                # (at worst a forged one aborts a connect), never during the session.
                raw, _ = proto.decode(data, None)
                if isinstance(raw, proto.Refuse) and raw.code in (proto.RefuseCode.AUTH, proto.RefuseCode.VERSION):
                    self._refusal = raw
            elif (self._info is None and reason in ("flags", "nan") and len(data) > 3
                  and data[3] == int(proto.MsgType.INFO)):
                self._bad_info = {"flags": "a lockstep value other than 0 / 1, or reserved bits / pad bytes set",
                                  "nan": "a non-finite number"}[reason]
            return
        if isinstance(pkt, proto.Refuse):
            c["refusals"] += 1
            if self._info is None:
                self._refusal = pkt
            elif pkt.code in (proto.RefuseCode.NO_SESSION, proto.RefuseCode.AUTH):
                self._latch(FaultCause.DISCONNECT, f"{self.url}: device ended our session ({pkt.code.name}: {pkt.text})")
            elif pkt.code is proto.RefuseCode.BAD_FIELD:
                self._latch(FaultCause.PROTOCOL, f"{self.url}: device refused a command ({pkt.text})")
            return
        if isinstance(pkt, proto.Info):
            if self._info is None and pkt.hello_nonce == self._hello_nonce and pkt.session:
                self._info = pkt
                self._session = pkt.session  # STATEs may follow INFO in the same poll
            return  # INFO for another HELLO, or after the session is set up: ignored
        if not isinstance(pkt, proto.State):
            c["corrupt"] += 1  # a device never sends HELLO / COMMAND / CONTROL
            return
        if pkt.session != self._session or not self._session:
            c["foreign"] += 1  # another session's STATE (a replay, or a device that restarted)
            if self._session and self._info is not None:
                self._latch(FaultCause.PROTOCOL, f"{self.url}: STATE of another session token "
                                                 f"(0x{pkt.session:08x}): a restarted or replaying device")
            return
        now = time.monotonic()
        last = self._state
        if last is not None:
            if pkt.seq == last.seq:
                c["duplicated"] += 1
                return
            if pkt.seq < last.seq:
                c["out_of_order"] += 1
                if pkt.seq < last.seq - REPLAY_WINDOW:
                    self._latch(FaultCause.PROTOCOL, f"{self.url}: STATE seq {pkt.seq} is {last.seq - pkt.seq} behind "
                                                     f"the newest ({last.seq}): a replay, not reordering")
                    return
                if c["lost"] > 0:
                    c["lost"] -= 1  # it was counted as lost when the gap opened
                return
            if pkt.epoch != last.epoch and not self._reset_pending:
                # a device changes epoch only when we ask for a RESET: anything else is a restarted
                # or replaying device, whose data must not be used
                c["epoch_faults"] += 1
                self._latch(FaultCause.PROTOCOL, f"{self.url}: device epoch changed {last.epoch} -> {pkt.epoch} "
                                                 "without a RESET (restarted or replaying device)")
                return
            gap = pkt.seq - last.seq - 1
            if gap > 0:
                # more STATEs missing than the device can have sent since the newest one: a forged
                # or broken seq, which must not skew the loss accounting (nor be the new newest)
                plausible = 2.0 * self.spec.nominal_rate_hz * (now - self._state_rx_s) + REPLAY_WINDOW
                if gap > plausible:
                    self._latch(FaultCause.PROTOCOL, f"{self.url}: STATE seq jumped {last.seq} -> {pkt.seq} "
                                                     f"({gap} missing; at most {plausible:.0f} possible)")
                    return
                c["lost"] += gap
                self._win_lost += gap
        c["rx_states"] += 1
        self._win_recv += 1
        self._state = pkt
        self._state_rx_s = now
        if self.wait_for_new and not self.lockstep:
            self._queue.append((pkt, now))
            if len(self._queue) > c.get("backlog_max", 0):
                c["backlog_max"] = len(self._queue)
        if pkt.cmd_valid and self._powered and pkt.cmd_seq < self._tx_seq <= pkt.cmd_seq + 4096:
            src = int(self._cmd_src_us[pkt.cmd_seq & 4095])
            if 0 <= src <= pkt.t_device_us and len(self._cmd_ages) < 1_000_000:
                self._cmd_ages.append(pkt.t_device_us - src)
        if pkt.cmd_valid and pkt.t_echo_us:
            rtt = (time.monotonic_ns() // 1000 - pkt.t_echo_us - pkt.echo_hold_us) * 1e-6
            if 0.0 <= rtt < 10.0:
                self._rtt_s = rtt
                if len(self._rtts) < 100_000:
                    self._rtts.append(rtt)
                if 0.5 * rtt > self.late_after_s:
                    c["late"] += 1
                    self._win_late += 1
                if not self.lockstep and self._poll_fresh:
                    self._judge_lag(rtt, self.max_lag_s)
        if now - self._win_t0 >= self.window_s:
            total = self._win_recv + self._win_lost
            loss = self._win_lost / total if total else 0.0
            late = self._win_late / self._win_recv if self._win_recv else 0.0
            self._degraded = loss > self.degraded_loss or late > self.degraded_late
            c["windows"] += 1
            c["degraded_windows"] += int(self._degraded)
            self._win_t0, self._win_recv, self._win_lost, self._win_late = now, 0, 0, 0

    def _judge_lag(self, rtt_s: float, bound_s: float) -> None:
        """Count answers whose round trip exceeds ``bound_s``; ``late_fault_after`` in a row latch
        FAULT(LATE_STATE)."""
        if rtt_s > self._lag_max_s:
            self._lag_max_s = rtt_s
        if rtt_s <= bound_s:
            self._late_run = 0
            return
        self._late_run += 1
        self.counters["lagging"] = self.counters.get("lagging", 0) + 1
        if self._late_run >= self.late_fault_after:
            self._latch(FaultCause.LATE_STATE,
                        f"{self.url}: the device's STATEs lag: round trip {rtt_s * 1e3:.1f} ms > {bound_s * 1e3:g} ms "
                        f"on {self._late_run} answers in a row")
