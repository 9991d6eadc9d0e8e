"""Wall-clock pacing of a tick function, with statistics: the one real-time loop of the project.

``RealtimeLoop`` paces ``tick()`` at ``rate_hz`` in **batches**: it busy-waits on
``time.perf_counter`` until the batch's release time, then runs ``batch_ticks`` ticks back to back.
By default it spins for the whole wait (``SPIN_WHOLE_WAIT``), as the servo threads of haptic
SDKs do: one core stays busy, and the tick's caches stay warm. With a finite ``spin_s`` it sleeps
(``time.sleep``) until ``spin_s`` before the release and spins the rest, giving the core back;
then the first tick after each sleep runs cold. ``haptic run --realtime --duration-s 60`` on a
shared 2-core VM, alternating minute by minute (README): sleeping until 1 ms before each batch,
the first tick of a batch took p50 82 / p99 343 us and 0.25-0.41 % of deadlines were missed,
mostly one-tick near misses on that tick; spinning the whole wait, 63 / 136 us and 0.005-0.006 %. Tick ``k`` is released at ``t0 + k/rate`` and its deadline is
``deadline_s`` later (default one period); it misses if it *completes* after its deadline. The
release times never drift: a late batch is followed by catch-up ticks, not a shifted schedule,
unless the loop falls more than ``max_lag_s`` behind, when it skips the ticks it cannot make up
(counted) and resyncs. This is MuJoCo's "step while simulation time lags wall time" with a bounded
lead (at most ``batch_ticks`` periods ahead of the wall clock), never one sleep per step.

Users: ``haptic run --realtime`` and the device emulator (drivers), ``haptic serve``'s physics
worker and its device loop (viewer). ``paced=False`` runs a device-paced tick (one that blocks
until the device's next sample) back to back and measures the stream instead.

Statistics: ``live`` (a :class:`LiveStats`, updated once per batch while running: steps, missed,
skipped, lateness histogram, real-time factor) and, at the end, :class:`LoopStats` (achieved rate,
deadline misses, wake-up jitter p50/p99/max, tick compute time p50/p99/max, worst lateness).
"""

from __future__ import annotations

import gc
import math
import os
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["LoopStats", "LiveStats", "RealtimeLoop", "enter_fifo", "leave_fifo", "realtime_section", "run_lockstep",
           "pacing_floor", "LATE_EDGES_S", "SPIN_WHOLE_WAIT", "RT_NAP_S"]

#: ``spin_s`` that never sleeps: the loop busy-waits for the whole of every wait (the default).
SPIN_WHOLE_WAIT = math.inf
#: Under a granted SCHED_FIFO the whole-wait spin naps this long once per batch (see
#: ``RealtimeLoop.run``): the kernel throttles a real-time task that never sleeps [s].
RT_NAP_S = 0.4e-3

#: Lateness histogram bin edges [s]: < 0.5, 1, 2, 5, 10, 20, 50 ms, more.
LATE_EDGES_S: tuple[float, ...] = (0.5e-3, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3, 50e-3)


@dataclass(frozen=True, slots=True, kw_only=True)
class LoopStats:
    """What a servo loop achieved."""

    mode: str
    """``"realtime"`` or ``"lockstep"``."""
    ticks: int
    """Ticks run."""
    duration_s: float
    """Wall-clock duration [s]."""
    target_rate_hz: float
    """Requested rate [Hz]."""
    achieved_rate_hz: float
    """ticks / duration [Hz]."""
    deadline_misses: int
    """Ticks that completed after their deadline (release + ``deadline_s``); 0 in lockstep."""
    miss_fraction: float
    """deadline_misses / ticks."""
    jitter_p50_s: float
    """Median wake-up lateness of a batch after its release [s]."""
    jitter_p99_s: float
    """99th percentile wake-up lateness [s]."""
    jitter_max_s: float
    """Worst wake-up lateness [s]."""
    tick_p50_s: float
    """Median compute time of one tick [s]."""
    tick_p99_s: float
    """99th percentile tick compute time [s]."""
    tick_max_s: float
    """Worst tick compute time [s]."""
    worst_lateness_s: float
    """Largest completion time past a deadline [s] (<= 0 when nothing missed)."""
    batch_ticks: int
    """Ticks per batch."""
    deadline_s: float = math.nan
    """The deadline after each tick's release [s]."""
    skipped: int = 0
    """Ticks skipped to resync after falling more than ``max_lag_s`` behind."""
    spin_s: float = math.nan
    """The loop's ``spin_s`` (inf: it spun the whole wait, never slept) [s]; NaN in lockstep."""
    nap_s: float = 0.0
    """The nap per batch that replaced part of a whole-wait spin under SCHED_FIFO [s] (0: none)."""
    first_tick_p50_s: float = math.nan
    """Median compute time of the first tick of each batch [s] (the one with the least slack; after a
    sleep it runs with cold caches); NaN in lockstep."""
    first_tick_p99_s: float = math.nan
    """99th percentile compute time of the first tick of each batch [s]."""

    def format(self) -> str:
        """Human-readable multi-line report."""
        us = 1e6
        if self.mode == "lockstep":
            return (
                f"lockstep loop: {self.ticks} ticks in {self.duration_s:.3f} s "
                f"({self.achieved_rate_hz / self.target_rate_hz:.1f} x real time at {self.target_rate_hz:g} Hz); "
                f"no deadlines apply\n"
                f"  tick time p50/p99/max: {self.tick_p50_s * us:.1f} / {self.tick_p99_s * us:.1f} / "
                f"{self.tick_max_s * us:.1f} us"
            )
        return (
            f"{self.mode} loop: {self.ticks} ticks in {self.duration_s:.3f} s, "
            f"achieved {self.achieved_rate_hz:.1f} Hz (target {self.target_rate_hz:.1f} Hz, batch {self.batch_ticks}"
            f"{self.spin_description()})\n"
            f"  deadline misses: {self.deadline_misses} ({100.0 * self.miss_fraction:.4f} %) of "
            f"{self.deadline_s * us:.0f} us deadlines" + (f", {self.skipped} ticks skipped to resync" if self.skipped else "")
            + "\n"
            f"  wake-up jitter p50/p99/max: {self.jitter_p50_s * us:.1f} / {self.jitter_p99_s * us:.1f} / "
            f"{self.jitter_max_s * us:.1f} us\n"
            f"  tick time p50/p99/max: {self.tick_p50_s * us:.1f} / {self.tick_p99_s * us:.1f} / "
            f"{self.tick_max_s * us:.1f} us (first of each batch p50/p99: {self.first_tick_p50_s * us:.1f} / "
            f"{self.first_tick_p99_s * us:.1f} us); worst lateness {self.worst_lateness_s * us:.1f} us"
        )

    def spin_description(self) -> str:
        """How the loop waited, for a report (", spinning the whole wait", ...; "" in lockstep)."""
        if self.spin_s == math.inf:
            if self.nap_s > 0:
                return f", spinning the whole wait but a {self.nap_s * 1e3:g} ms nap per batch (SCHED_FIFO)"
            return ", spinning the whole wait"
        if self.spin_s == 0:
            return ", sleeping until each release (no spin)"
        if self.spin_s > 0:
            return f", sleeping until {self.spin_s * 1e3:g} ms before each release, then spinning"
        return ""

    def as_dict(self) -> dict:
        """Plain dict (JSON-ready; ``spin_whole_wait`` says what an infinite ``spin_s`` means)."""
        d = {f: getattr(self, f) for f in self.__dataclass_fields__}
        d["spin_whole_wait"] = self.spin_s == math.inf
        return d


@dataclass(slots=True)
class LiveStats:
    """Counters of a running loop, updated once per batch (read from other threads)."""

    steps: int = 0
    """Ticks executed."""
    missed: int = 0
    """Ticks that completed after their deadline."""
    skipped: int = 0
    """Ticks dropped to resync after falling more than ``max_lag_s`` behind."""
    max_late_s: float = 0.0
    """Largest lateness of a tick past its release [s]."""
    busy_s: float = 0.0
    """Wall time spent ticking [s]."""
    rtf: float = 0.0
    """Real-time factor over the last ~1 s (ticks x period / wall time)."""
    wall_s: float = 0.0
    """Wall time the loop has been running unpaused [s]."""
    late_hist: list = field(default_factory=lambda: [0] * (len(LATE_EDGES_S) + 1))
    """Lateness histogram over ``LATE_EDGES_S``."""
    period_s: float = 4.0e-4
    """The loop's period [s]."""

    @property
    def miss_fraction(self) -> float:
        """(missed + skipped) / (steps + skipped)."""
        return (self.missed + self.skipped) / max(1, self.steps + self.skipped)

    @property
    def rtf_total(self) -> float:
        """Real-time factor since the start."""
        return self.steps * self.period_s / self.wall_s if self.wall_s > 0 else 0.0


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else math.nan


def enter_fifo(priority: int | None, who: str = "haptic"):
    """Put the calling thread under ``SCHED_FIFO`` at ``priority`` (1-99; Linux, root or
    CAP_SYS_NICE). Returns what :func:`leave_fifo` restores, or None when ``priority`` is None, the
    platform has no such call, or it was refused (then one line on standard error says why and
    the thread runs at normal priority)."""
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return None
    if not (isinstance(priority, int) and 1 <= priority <= 99):
        raise ValueError(f"SCHED_FIFO priority must be an int in 1..99, got {priority!r}")
    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError) as exc:
        print(f"{who}: SCHED_FIFO {priority} refused ({exc}); running at normal priority", file=sys.stderr)
        return None
    return old


def leave_fifo(old) -> None:
    """Undo :func:`enter_fifo` (``old`` its result; None: nothing to undo)."""
    if old is not None:
        try:
            os.sched_setscheduler(0, old[0], old[1])
        except OSError:
            pass


@contextmanager
def realtime_section(priority: int | None, *, pause_gc: bool = True, who: str = "haptic"):
    """A block run as :class:`RealtimeLoop` runs its ticks, for a loop that paces itself (a device's
    stream, ``haptic bilateral --device``): under ``SCHED_FIFO`` at ``priority`` (None: normal
    priority) and, with ``pause_gc``, with the cyclic garbage collector collected first and then
    off (a gen-2 pass is a pause of milliseconds). Yields whether ``SCHED_FIFO`` was granted."""
    old = enter_fifo(priority, who)
    gc_was_enabled = gc.isenabled()
    if pause_gc:
        gc.collect()
        gc.disable()
    try:
        yield old is not None
    finally:
        if pause_gc and gc_was_enabled:
            gc.enable()
        leave_fifo(old)


class RealtimeLoop:
    """Pace a tick function against the wall clock (see the module docstring).

    Args:
        tick: called once per period with no arguments; its return value is ignored.
        rate_hz: tick rate [Hz] (2500 for the paper's Ts = 0.4 ms).
        batch_ticks: ticks per batch (>= 1); larger batches sleep longer and more reliably.
        spin_s: the last part of each wait spent spinning instead of sleeping [s]; the default
            ``SPIN_WHOLE_WAIT`` (inf) never sleeps (module docstring), 0 never spins. Under a
            granted SCHED_FIFO the whole-wait spin naps ``RT_NAP_S`` once per batch (the kernel
            throttles a real-time task that never sleeps).
        deadline_s: a tick misses when it completes this long after its release [s] (default
            one period).
        max_lag_s: falling further behind than this skips ticks and resyncs [s] (default never).
        on_batch: called once before every batch (commands from another thread, status).
        switch_interval_s: ``sys.setswitchinterval`` while running, so another Python thread cannot
            hold the GIL for the default 5 ms (restored afterwards).
        rt_priority: if set, run the loop thread under ``SCHED_FIFO`` at this priority (1-99; Linux,
            needs root or CAP_SYS_NICE; restored afterwards).
        paced: False for a device-paced tick (one that blocks until the device's next sample):
            no sleeping or spinning; lateness is the gap between ticks beyond one period.
        pause_gc: collect, then disable the cyclic garbage collector while running (a gen-2 pass
            can take milliseconds; reference counting still frees everything the tick allocates).
    """

    def __init__(self, tick: Callable[[], object], rate_hz: float = 2500.0, *, batch_ticks: int = 8,
                 spin_s: float = SPIN_WHOLE_WAIT, deadline_s: float | None = None, max_lag_s: float = math.inf,
                 on_batch: Callable[[], object] | None = None, switch_interval_s: float = 5.0e-4,
                 pause_gc: bool = True, rt_priority: int | None = None, paced: bool = True) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
        if not isinstance(batch_ticks, int) or batch_ticks < 1:
            raise ValueError(f"batch_ticks must be an int >= 1, got {batch_ticks!r}")
        if rt_priority is not None and not (isinstance(rt_priority, int) and 1 <= rt_priority <= 99):
            raise ValueError(f"rt_priority must be None or an int in 1..99 (SCHED_FIFO), got {rt_priority!r}")
        if not spin_s >= 0:  # NaN fails too; inf is SPIN_WHOLE_WAIT
            raise ValueError(f"spin_s must be >= 0 (inf: spin the whole wait), got {spin_s!r}")
        self.tick = tick
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.batch_ticks = batch_ticks
        self.spin_s = spin_s
        self.deadline_s = self.period_s if deadline_s is None else float(deadline_s)
        if not (self.deadline_s > 0 and math.isfinite(self.deadline_s)):
            raise ValueError(f"deadline_s must be finite and > 0, got {deadline_s!r}")
        if not (max_lag_s > 0):
            raise ValueError(f"max_lag_s must be > 0 (inf: never skip), got {max_lag_s!r}")
        self.max_lag_s = float(max_lag_s)
        self.on_batch = on_batch
        self.switch_interval_s = switch_interval_s
        self.pause_gc = pause_gc
        self.rt_priority = rt_priority
        self.paced = paced
        self.paused = False
        """While True the loop idles (10 ms sleeps) and restarts its schedule when resumed."""
        self.rt_applied = False
        """Whether ``SCHED_FIFO`` was granted on the last run."""
        self.live = LiveStats(period_s=self.period_s)
        """Counters of the running loop (updated once per batch)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_stats: LoopStats | None = None

    def stop(self) -> None:
        """Ask a running loop to finish after the current batch (thread-safe, signal-safe)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        """``stop()`` was called."""
        return self._stop.is_set()

    def start(self, duration_s: float | None = None) -> threading.Thread:
        """Run in a background thread; ``stop()`` ends it, ``last_stats`` holds the result."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, kwargs={"duration_s": duration_s}, name="servo", daemon=True)
        self._thread.start()
        return self._thread

    def join(self, timeout_s: float | None = None) -> LoopStats | None:
        """Wait for a ``start()``-ed loop; returns its stats."""
        if self._thread is not None:
            self._thread.join(timeout_s)
        return self.last_stats

    def run(self, duration_s: float | None = None, *, n_ticks: int | None = None) -> LoopStats:
        """Run until ``duration_s`` elapsed, ``n_ticks`` ran or ``stop()`` (or KeyboardInterrupt).

        Returns:
            The loop statistics (also in ``last_stats``).
        """
        if n_ticks is None:
            n_ticks = int(round(duration_s * self.rate_hz)) if duration_s is not None else 1 << 62
        store = min(n_ticks, 2_000_000)  # 13 minutes at 2.5 kHz; later ticks are counted, not stored
        tick_time = np.empty(store)
        lateness = np.empty(store)
        n_batches = (store + self.batch_ticks - 1) // self.batch_ticks
        wake = np.empty(n_batches)
        first = np.empty(n_batches, dtype=np.int64)  # index of each batch's first tick
        period, batch, spin, deadline = self.period_s, self.batch_ticks, self.spin_s, self.deadline_s
        max_lag = self.max_lag_s
        tick = self.tick
        clock = time.perf_counter
        sleep = time.sleep
        live = self.live
        hist = live.late_hist
        edges = LATE_EDGES_S
        n_edges = len(edges)
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(self.switch_interval_s)
        # SCHED_FIFO and the paused collector: the one realtime_section (entered here, left in finally)
        section = realtime_section(self.rt_priority, pause_gc=self.pause_gc, who="RealtimeLoop")
        self.rt_applied = section.__enter__()
        rt_nap = 0.0
        if self.rt_applied and spin == SPIN_WHOLE_WAIT:
            # A SCHED_FIFO task that never sleeps is throttled by the kernel (sched_rt_runtime_us:
            # by default 50 ms off the CPU in every second, 5 % of the deadlines at once): under
            # FIFO the loop naps RT_NAP_S once per batch (if the wait allows) and spins the rest.
            rt_nap = RT_NAP_S
        k = 0  # ticks on the schedule (run + skipped)
        ran = 0
        b = 0
        misses = 0
        skipped = 0
        self._stop.clear()
        t0 = clock() + 1.0e-3
        t_start = t0
        last_end = t0
        rtf_wall0, rtf_steps0 = t0, 0
        if not self.paced and n_ticks > 0:
            # Device-paced: the first tick blocks until the device's stream arrives; the schedule
            # is anchored there, so the statistics measure the stream as the host sees it.
            t_a = clock()
            tick()
            t_b = clock()
            t0 = t_b - period
            t_start = t0
            last_end = t_b
            tick_time[0], lateness[0] = t_b - t_a, 0.0
            k = ran = 1
        try:
            while k < n_ticks and not self._stop.is_set():
                hook = self.on_batch
                if hook is not None:
                    hook()
                if self.paused:
                    sleep(0.01)
                    t0 = clock() - k * period  # restart the schedule where it stands
                    rtf_wall0, rtf_steps0 = clock(), ran
                    live.rtf = 0.0
                    last_end = clock()
                    continue
                release = t0 + k * period
                if self.paced:
                    now = clock()
                    if now - release > max_lag:
                        lag = int((now - release) / period)
                        skipped += lag
                        k += lag
                        release = t0 + k * period
                    rem = release - clock()
                    if rt_nap:
                        if rem > 2.0 * rt_nap:
                            sleep(rt_nap)
                    elif rem > spin:
                        sleep(rem - spin)
                    while clock() < release:
                        pass
                start = clock()
                if b < n_batches:
                    wake[b] = start - release
                    first[b] = ran
                b += 1
                b0 = start
                for _ in range(min(batch, n_ticks - k)):
                    t_a = clock()
                    tick()
                    t_b = clock()
                    if self.paced:
                        late = t_b - (t0 + k * period)
                    else:
                        late = t_b - last_end - period  # the gap between two ticks beyond one period
                    last_end = t_b
                    if late > deadline:
                        misses += 1
                    if late > live.max_late_s:
                        live.max_late_s = late
                    i = 0
                    while i < n_edges and late >= edges[i]:
                        i += 1
                    hist[i] += 1
                    if ran < store:
                        tick_time[ran] = t_b - t_a
                        lateness[ran] = late - deadline
                    k += 1
                    ran += 1
                end = clock()
                live.steps = ran
                live.missed = misses
                live.skipped = skipped
                live.busy_s += end - b0
                live.wall_s = end - t_start
                if end - rtf_wall0 >= 1.0:
                    live.rtf = (ran - rtf_steps0) * period / (end - rtf_wall0)
                    rtf_wall0, rtf_steps0 = end, ran
        except KeyboardInterrupt:
            pass
        finally:
            sys.setswitchinterval(old_switch)
            section.__exit__(None, None, None)
        duration = max(clock() - t_start, 1e-12)
        m = min(ran, store)
        tt, lt, wk = tick_time[:m], lateness[:m], wake[: min(b, n_batches)]
        ft = first[: min(b, n_batches)]
        ft = tt[ft[ft < m]]
        stats = LoopStats(
            mode="realtime", ticks=ran, duration_s=duration, target_rate_hz=self.rate_hz,
            achieved_rate_hz=ran / duration, deadline_misses=misses, miss_fraction=misses / ran if ran else 0.0,
            jitter_p50_s=_pct(wk, 50), jitter_p99_s=_pct(wk, 99), jitter_max_s=float(wk.max()) if wk.size else math.nan,
            tick_p50_s=_pct(tt, 50), tick_p99_s=_pct(tt, 99), tick_max_s=float(tt.max()) if tt.size else math.nan,
            worst_lateness_s=float(lt.max()) if lt.size else math.nan, batch_ticks=batch,
            deadline_s=deadline, skipped=skipped, spin_s=spin, nap_s=rt_nap, first_tick_p50_s=_pct(ft, 50),
            first_tick_p99_s=_pct(ft, 99),
        )
        self.last_stats = stats
        return stats


def pacing_floor(duration_s: float, rate_hz: float = 2500.0, *, batch_ticks: int = 8,
                 spin_s: float = SPIN_WHOLE_WAIT) -> LoopStats:
    """``RealtimeLoop`` (the defaults of ``haptic run --realtime``) with a tick that does nothing.

    Its deadline misses are what this machine's scheduler imposes on *any* loop at ``rate_hz``
    without SCHED_FIFO: a tick cannot miss fewer deadlines than the empty one (``haptic bench
    --pacing-floor``).
    """
    return RealtimeLoop(lambda: None, rate_hz, batch_ticks=batch_ticks, spin_s=spin_s).run(duration_s)


def run_lockstep(tick: Callable[[], object], n_ticks: int, *, rate_hz: float = 2500.0,
                 should_stop: Callable[[], bool] | None = None) -> LoopStats:
    """Run ``n_ticks`` ticks back to back (deterministic, no pacing) and time them.

    ``should_stop()`` (optional) is asked after every tick; True ends the run early.

    Returns:
        ``LoopStats`` with ``mode="lockstep"``; ``achieved_rate_hz`` is how much faster than real
        time the loop runs times ``rate_hz``; no deadlines apply (misses = 0, jitter NaN).
    """
    tick_time = np.empty(n_ticks)
    clock = time.perf_counter
    t_start = clock()
    k = 0
    while k < n_ticks:
        t_a = clock()
        tick()
        tick_time[k] = clock() - t_a
        k += 1
        if should_stop is not None and should_stop():
            break
    duration = max(clock() - t_start, 1e-12)
    tt = tick_time[:k]
    return LoopStats(
        mode="lockstep", ticks=k, duration_s=duration, target_rate_hz=rate_hz,
        achieved_rate_hz=k / duration, deadline_misses=0, miss_fraction=0.0,
        jitter_p50_s=math.nan, jitter_p99_s=math.nan, jitter_max_s=math.nan,
        tick_p50_s=_pct(tt, 50), tick_p99_s=_pct(tt, 99),
        tick_max_s=float(tt.max()) if k else math.nan, worst_lateness_s=math.nan, batch_ticks=1,
    )
