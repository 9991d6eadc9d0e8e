"""The page of ``haptic serve --slave udp://HOST:PORT`` (``viewer.remote_slave``): the simulated
page (``viewer.server.ViewerServer``) with the slave marked remote, a status block for the link
(its URL, lockstep or real time, the round trip, loss and jitter the slave declares, the
architecture, the counters and lost messages, up or **slave link down** with the reason and the
master's motors at 0 N) and a *Reconnect slave* button (a new session with the slave, the master
from home)."""

from __future__ import annotations

import viser

from viewer.server import ViewerServer, _ClientUi
from viewer.session import SIGNALS_RING

__all__ = ["RemoteViewerServer", "link_lines"]


def link_lines(st: dict) -> str:
    """The link's status (``RemoteSlaveSession.link_status``) as the page's markdown lines."""
    if not st:
        return "slave: remote, status pending…  \n"
    if st.get("error"):
        return f"**slave link down**: {st['error']}  \n"
    mode = "lockstep" if st.get("lockstep") else "real time (its own clock)"
    rt = st.get("round_trip_ms")
    decl = ("declared by the slave: round trip " + (f"{rt:g} ms" if rt is not None else "?")
            + f", loss {100 * (st.get('loss') or 0):g} %, jitter {st.get('jitter_ms') or 0:g} ms"
            + f" · TTL {st.get('ttl_ms', 0):g} ms")
    head = (f"slave **remote**: `{st.get('url')}` ({mode}) · {st.get('architecture')} · environment "
            f"{'wall +x and sample -z' if st.get('environment') == 'scene' else 'free space'}  \n{decl}  \n")
    counts = (f"rx {st.get('rx_ups', 0)} UPs · tx {st.get('tx_downs', 0)} DOWNs · lost {st.get('lost', 0)} · "
              f"retransmits {st.get('retransmits', 0)} · late ticks {st.get('late_ticks', 0)} · sessions "
              f"{st.get('connections', 0)} · link downs {st.get('link_downs', 0)}")
    if st.get("down"):
        state = (f"**slave link down**: {st.get('fault') or st.get('down_reason')}; master motors "
                 f"{st.get('motor_applied_max_n', 0.0):.3f} N · press **Reconnect slave** (the master restarts from home)")
    else:
        state = "link **up**"
    note = st.get("note") or ""
    if st.get("reconnecting"):
        note = "reconnecting…"
    return head + state + "  \n" + counts + "  \n" + (f"*{note}*  \n" if note else "")


class _RemoteClientUi(_ClientUi):
    """The simulated page's controls plus *Reconnect slave*."""

    def __init__(self, owner: "RemoteViewerServer", client) -> None:
        super().__init__(owner, client)
        gui = client.gui
        with gui.add_folder("Slave link", order=4):
            self.reconnect = gui.add_button("Reconnect slave", icon=viser.Icon.PLUG_CONNECTED,
                                            hint="a new session with haptic slave; the master restarts from home")
        self.reconnect.on_click(lambda _: self._guard(owner.session.reconnect))
        self.controls.append(self.reconnect)


class RemoteViewerServer(ViewerServer):
    """``ViewerServer`` for a :class:`viewer.remote_slave.RemoteSlaveSession` (or its process)."""

    _client_ui = _RemoteClientUi

    def render_once(self) -> None:
        super().render_once()
        self.slave_label.text = "slave (remote, as it reports): " + self.slave_label.text

    def toggle_recording(self) -> None:
        """The simulated page's recording, its parameters naming the slave's URL and architecture."""
        s = self.session
        self._toggle_recorder("serve", SIGNALS_RING, lambda: {**s.config.summary(), "slave": s.slave_url,
                                                              "architecture": s.link_status().get("architecture")})

    def _readout(self, rows, n_plot: int) -> str:
        return link_lines(self.session.link_status()) + super()._readout(rows, n_plot)
