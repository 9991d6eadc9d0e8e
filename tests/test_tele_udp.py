"""The slave across UDP (issue 20): ``haptic slave``, ``UdpLink``, the tele protocol and its rules.

Everything here sends only to 127.0.0.1 and binds port 0 (a free port, reported). Lockstep runs
are compared with the in-process channel bit for bit; nothing asserts on wall-clock speed, and
the TTLs are generous (the machine is shared).
"""

from __future__ import annotations

import math
import re
import socket
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from controllers.teleop import DOWN_LEN, UP_LEN, new_down, new_up
from haptic.cli import main
from haptic.params import CONTROL_PERIOD_S
from haptic.tele import protocol as tp
from haptic.tele.link import LinkDown
from haptic.tele.server import SlaveServer, check_hello
from haptic.tele.udp import SlaveLinkError, UdpLink, parse_slave_url

ROOT = Path(__file__).resolve().parent.parent
DT = CONTROL_PERIOD_S
KEY = b"0123456789abcdef"
#: the keys the must-show comparison checks (every figure of the contact table)
FIGURES = ("k_felt_n_per_m", "slave_tracking_rms_m", "force_error_rms_n", "force_error_rel", "max_operator_force_n",
           "max_slave_force_n", "hold_force_p2p_n", "limit_cycle_free", "contact_fraction", "chatter_felt_rms_n",
           "chatter_motor_rms_n")


def _slave_proc(*args: str):
    """``haptic slave --port 0 ...`` in another process; returns (process, port)."""
    p = subprocess.Popen([sys.executable, "-m", "haptic", "slave", "--port", "0", *args], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    m = re.search(r"udp://127\.0\.0\.1:(\d+)", line)
    if m is None:
        p.kill()
        raise AssertionError(f"haptic slave printed {line!r}; stderr {p.stderr.read()}")
    return p, int(m.group(1))


def _stop(p) -> str:
    if p.poll() is None:
        p.terminate()
    try:
        out, _ = p.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        p.kill()
        out, _ = p.communicate()
    return out


def _hello(**over) -> tp.Hello:
    v = dict(seq=0, t_send_us=0, nonce=7, down_len=DOWN_LEN, up_len=UP_LEN, environment=1, ttl_us=250_000, dt_s=DT,
             alpha_p=1e-4, alpha_p_rot=4e-3, alpha_f=1e3, alpha_f_rot=1e3, architecture="position-force",
             arch_params="{}")
    v.update(over)
    return tp.Hello(**v)


def _scaling():
    from haptic.experiments.contact import _scaling

    return _scaling(1e3)


def _link(port: int, **kw) -> UdpLink:
    from haptic.bilateral import MASTER_FORCE_LIMITS

    kw.setdefault("architecture", "position-force")
    kw.setdefault("environment", "wall")
    return UdpLink(kw.pop("url", f"udp://127.0.0.1:{port}?ttl_ms=1000"), scaling=_scaling(), dt_s=DT,
                   force_limits=MASTER_FORCE_LIMITS, **kw)


# ------------------------------------------------------------------------------------------ wire format
def _doc_messages() -> list[tuple[str, bytes]]:
    return tp.doc_messages(KEY)


def _hexdump(data: bytes) -> str:
    return tp.hexdump(data)


def test_the_doc_hex_dumps_are_the_bytes_on_the_wire_and_decode():
    doc = (ROOT / "docs" / "slave-protocol.md").read_text()
    for title, data in _doc_messages():
        m = re.search(rf"\*\*{re.escape(title)} \((\d+) bytes\)\*\*:\n```\n(.*?)\n```", doc, re.S)
        assert m, f"docs/slave-protocol.md has no hex dump titled {title!r}"
        assert int(m.group(1)) == len(data), title
        got = bytes.fromhex(" ".join(line[6:] for line in m.group(2).splitlines()))
        assert got == data, (f"{title}: the doc's dump is not what encode_* puts on the wire (the message layout "
                             "of controllers.teleop changed?): paste `python -m haptic.tele.protocol` under "
                             f"'## Hex dumps' and update the byte tables:\n{_hexdump(data)}")
        pkt, why = tp.decode(got, KEY if "authenticated" in title else None)
        assert pkt is not None, (title, why)
    pkt, _ = tp.decode(_doc_messages()[3][1])
    assert isinstance(pkt, tp.Down) and pkt.seq == 41 and pkt.values[4] == 0.012 and pkt.session == 0x5EEDC0DE


def test_every_message_round_trips_and_sizes_match_the_tables():
    for _, data in _doc_messages():
        key = KEY if data[6] & 1 else None
        pkt, why = tp.decode(data, key)
        assert why == "" and pkt is not None
    doc = (ROOT / "docs" / "slave-protocol.md").read_text()
    for t in (tp.MsgType.HELLO, tp.MsgType.INFO, tp.MsgType.DOWN, tp.MsgType.CONTROL, tp.MsgType.REFUSE):
        n, a = tp.packet_size(t), tp.packet_size(t, auth=True)
        row = f"| {t.name} | " + ("master -> slave" if t in (tp.MsgType.HELLO, tp.MsgType.DOWN, tp.MsgType.CONTROL)
                                  else "slave -> master") + f" | {n - 28} | {n} | {a} |"
        assert row in doc, f"docs/slave-protocol.md's size table lacks {row!r} (controllers.teleop's layout changed?)"
    one = 8 * UP_LEN
    assert f"| UP | slave -> master | 16 + {one} x count (count 0..3) | 44 / {44 + one} / {44 + 2 * one} / {44 + 3 * one} |" in doc
    assert tp.packet_size(tp.MsgType.UP, count=3, auth=True) <= 1472  # one Ethernet MTU, no fragments


def test_decode_never_raises_and_rejects_every_corruption():
    rng = np.random.default_rng(5)
    for _, data in _doc_messages():
        key = KEY if data[6] & 1 else None
        for cut in range(len(data)):
            assert tp.decode(data[:cut], key)[0] is None
        for _ in range(200):
            b = bytearray(data)
            b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
            pkt, why = tp.decode(bytes(b), key)
            assert pkt is None and why
        assert tp.decode(data + b"\0", key)[0] is None
    for _ in range(500):
        tp.decode(rng.bytes(int(rng.integers(0, 1500))))


def _crc_frame(head: bytes, payload: bytes) -> bytes:
    body = head + payload
    return body + struct.pack("<I", zlib.crc32(body))


def test_nan_and_inconsistent_fields_are_rejected_even_with_a_valid_crc():
    tok = 5
    vals = list(new_down(3))
    vals[5] = math.nan
    payload = struct.pack("<IB3s", 1, 1, b"\0\0\0") + struct.pack(f"<{DOWN_LEN}d", *vals)
    head = tp.HEADER.pack(tp.MAGIC, 1, int(tp.MsgType.DOWN), len(payload), 0, 3, 0, tok)
    assert tp.decode(_crc_frame(head, payload)) == (None, "nan")
    vals[5] = 0.0
    payload = struct.pack("<IB3s", 1, 1, b"\0\0\0") + struct.pack(f"<{DOWN_LEN}d", *vals)
    head = tp.HEADER.pack(tp.MAGIC, 1, int(tp.MsgType.DOWN), len(payload), 0, 99, 0, tok)  # seq 99, message tick 3
    assert tp.decode(_crc_frame(head, payload)) == (None, "seq_mismatch")
    # a device-protocol datagram is never a slave one
    from haptic.drivers import protocol as dp

    assert tp.decode(dp.encode_hello(0, 0, 1))[1] == "magic"


@pytest.mark.parametrize("field, value, words", [
    ("alpha_f", 1e9, "alpha_f 1000000000.0 outside"),
    ("alpha_p", 0.0, "alpha_p 0.0 outside"),
    ("alpha_p_rot", 2.0, "alpha_p_rot 2.0 outside"),
    ("environment", 9, "environment code 9 unknown"),
    ("ttl_us", 0, "ttl_us 0 outside"),
    ("dt_s", 1e-3, "dt_s 0.001 is not this slave's control period"),
    ("architecture", "telepathy", "architecture 'telepathy' unknown"),
    ("down_len", 3, "message layout down_len 3"),
    ("arch_params", '{"z": NaN}', "NaN"),
    ("arch_params", "[1, 2]", "must be a JSON object"),
    ("arch_params", '{"bogus": 1}', "bogus"),
    ("arch_params", '{"a": {"b": 1}}', "arch_params.a has a value of type dict"),
    ("arch_params", "{nope", "not JSON"),
])
def test_a_bad_handshake_is_refused_naming_the_value(field, value, words):
    assert words in check_hello(_hello(**{field: value}), DT)
    assert check_hello(_hello(), DT) == ""


def test_the_slave_refuses_over_the_wire_and_the_master_says_why_in_one_error():
    with SlaveServer(port=0, lockstep=True) as srv:
        link = _link(srv.port, arch_params={"bogus": 1})
        with pytest.raises(SlaveLinkError, match=r"refused the session \(BAD_CONFIG\).*bogus"):
            link.reset()
        # a keyed slave refuses an unkeyed master in words
    with SlaveServer(port=0, lockstep=True, key=KEY) as srv:
        with pytest.raises(SlaveLinkError, match=r"\(AUTH\): this slave requires an HMAC"):
            _link(srv.port).reset()
        assert srv.stats()["auth_failed"] >= 1


def test_urls_are_checked_before_anything_is_sent():
    assert parse_slave_url("udp://127.0.0.1:7710?ttl_ms=50") == ("127.0.0.1", 7710,
                                                                 {"ttl_ms": 50.0, "connect_timeout_ms": 3000.0,
                                                                  "key_file": None})
    for url, words in [("http://127.0.0.1:7710", "not a udp://HOST:PORT URL"),
                       ("udp://127.0.0.1:70000", "port"), ("udp://127.0.0.1", "expected udp://HOST:PORT"),
                       ("udp://127.0.0.1:7710?ttl=5", "unknown option 'ttl'"),
                       ("udp://127.0.0.1:7710?ttl_ms=0", "ttl_ms='0' outside 1..2000"),
                       ("udp://127.0.0.1:7710?ttl_ms=nan", "outside")]:
        with pytest.raises(SlaveLinkError, match=re.escape(words)):
            parse_slave_url(url)


# ------------------------------------------------------------------------------------------ CLI errors
@pytest.mark.parametrize("argv, words", [
    (["contact", "--slave", "udp://127.0.0.1:70000"], "udp://127.0.0.1:70000"),
    (["contact", "--slave", "tcp://127.0.0.1:7710"], "not a udp://HOST:PORT URL"),
    (["contact", "--slave", "udp://127.0.0.1:7710?bogus=1"], "unknown option 'bogus'"),
    (["bilateral", "--slave", "udp://127.0.0.1:0"], "port"),
    (["slave", "--loss", "2"], "--loss: must be a fraction from 0 to 1, got '2'"),
    (["slave", "--delay-ms", "nan"], "--delay-ms: must be a number of ms"),
    (["slave", "--jitter-ms", "-1"], "--jitter-ms: must be a number of ms"),
    (["slave", "--port", "70000"], "--port: must be a port in 0..65535"),
    (["slave", "--seed", "-3"], "--seed: must be an integer"),
    (["slave", "--key-file", "/no/such/key"], "--key-file"),
])
def test_bad_options_exit_2_in_one_line_naming_the_value(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in err, err


def test_a_master_without_a_slave_exits_2_naming_the_url(capsys):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a port that answers nothing
    port = s.getsockname()[1]
    try:
        rc = main(["contact", "--env", "wall", "--mode", "pd", "--quiet", "--slave",
                   f"udp://127.0.0.1:{port}?connect_timeout_ms=300"])
    finally:
        s.close()
    err = capsys.readouterr().err
    assert rc == 2 and f"slave link udp://127.0.0.1:{port}: no INFO answer" in err and "Traceback" not in err


def test_the_slave_binds_loopback_by_default_and_prints_its_port():
    srv = SlaveServer(port=0)
    try:
        port = srv.bind()
        assert srv._sock.getsockname() == ("127.0.0.1", port) and port > 0
    finally:
        srv.stop()
    p, port = _slave_proc("--duration-s", "0.3")
    out = _stop(p)
    assert p.returncode == 0 and port > 0 and "slave statistics:" in out


def test_serving_beyond_loopback_without_a_key_is_refused(capsys):
    assert main(["slave", "--host", "0.0.0.0", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "beyond loopback" in err and "--key-file" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(ValueError, match="beyond loopback"):
        SlaveServer(host="0.0.0.0", port=0).bind()


def _ns_available() -> bool:
    import shutil

    if shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0


@pytest.mark.skipif(not _ns_available(), reason="unshare -n (a network namespace of its own) is not permitted here")
def test_an_unkeyed_master_refuses_a_slave_beyond_loopback_before_any_datagram():
    """In a network namespace of its own (``unshare -n``: only a loopback interface, nothing leaves
    the machine), as tests/test_drivers_devices.py does for the device."""
    code = ("import socket\n"
            "sent = []\n"
            "for name in ('sendto', 'send'):\n"
            "    orig = getattr(socket.socket, name)\n"
            "    def wrap(self, *a, _o=orig):\n"
            "        sent.append(a[0])\n"
            "        return _o(self, *a)\n"
            "    setattr(socket.socket, name, wrap)\n"
            "from haptic.cli import main\n"
            "rc = main(['contact', '--env', 'wall', '--mode', 'pd', '--slave', 'udp://10.255.255.1:7710'])\n"
            "print('RC', rc, 'SENT', len(sent))\n")
    import os

    r = subprocess.run(["unshare", "-n", sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=300, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert "RC 2 SENT 0" in r.stdout, r.stdout + r.stderr
    assert "beyond loopback" in r.stderr and "key_file" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------------------------------ must-show (a)
@pytest.mark.parametrize("delay_ms,arch", [(0.0, "position-force"), (10.0, "position-force"), (10.0, None)])
def test_a_lockstep_slave_in_another_process_gives_the_in_process_channel_figures(delay_ms, arch):
    """Issue 20, must-show (a): the contact run on the wall with ``haptic slave --lockstep --delay-ms D``
    in another process equals the in-process channel model's run (``round_trip(D)``) bit for bit (same
    machine, two runs of the same arithmetic), for position-force and the default architecture (None:
    the master designs it for the round trip the slave declares, as an in-process run does for its own)."""
    from haptic.experiments.contact import run_contact
    from haptic.tele.channel import round_trip

    p, port = _slave_proc("--lockstep", "--delay-ms", str(delay_ms))
    try:
        udp = run_contact("pd_sm", "wall", architecture=arch, slave_url=f"udp://127.0.0.1:{port}?ttl_ms=2000")
    finally:
        out = _stop(p)
    assert "ended by the master (BYE)" in out
    inproc = run_contact("pd_sm", "wall", architecture=arch, channel=round_trip(delay_ms))
    for key in FIGURES:
        assert udp[key] == inproc[key], key
    assert udp["limit_cycle_free"]


@pytest.mark.parametrize("keyed, delay_ms, loss, jitter_ms, duplicate", [
    (True, 2.0, 0.2, 0.0, 0.0),  # HMAC on every datagram, a lossy channel
    (False, 4.0, 0.05, 8.0, 0.3),  # jitter of 20 periods and duplicates: several up messages due at once
])
def test_a_lockstep_link_delivers_what_the_in_process_channel_delivers(keyed, delay_ms, loss, jitter_ms, duplicate,
                                                                         tmp_path):
    """Tick by tick, the up messages the master receives across UDP are those of ``InProcessLink`` with
    the same channel parameters (answers of several parts included)."""
    from haptic.bilateral import BilateralParams
    from haptic.tele.channel import round_trip
    from haptic.tele.link import InProcessLink, SlaveStation
    from haptic.tele.server import environment_for

    kf = tmp_path / "key"
    kf.write_bytes(KEY)
    fi = dict(delay_ms=delay_ms, loss=loss, jitter_ms=jitter_ms, duplicate=duplicate, seed=3)
    with SlaveServer(port=0, lockstep=True, key=KEY if keyed else None, **fi) as srv:
        url = f"udp://127.0.0.1:{srv.port}?ttl_ms=2000" + (f"&key_file={kf}" if keyed else "")
        link = _link(srv.port, url=url)
        params = BilateralParams().replace(scaling=_scaling())
        ref = InProcessLink(SlaveStation(params, "position-force", DT, environment=environment_for(1)),
                            *round_trip(delay_ms, loss, jitter_ms=jitter_ms, duplicate=duplicate, seed=3))
        link.reset()
        got_a, got_b, most = [], [], 0
        for k in range(600):
            a, b = link.receive(k), ref.receive(k)
            most = max(most, len(a))
            got_a.append([u.tolist() for u in a])
            got_b.append([u.tolist() for u in b])
            d = new_down(k)
            d[4] = 1e-4 * k  # the master moves along x
            link.send(k, d)
            ref.send(k, d)
            link.step(k)
            ref.step(k)
        link.close()
    assert got_a == got_b and sum(map(len, got_a)) > 300
    if jitter_ms:
        assert most > tp.UP_PER_DATAGRAM  # some answers took more than one datagram


# ------------------------------------------------------------------------------------------ must-show (b)
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_killing_the_slave_mid_contact_zeroes_the_force_within_one_ttl(mode, monkeypatch):
    """Issue 20, must-show (b): ``haptic slave`` killed (SIGKILL) while the master pushes the wall:
    the master's applied motor force is 0 N within one TTL of the slave's last message, and the run
    ends with ``LinkDown`` naming the slave link."""
    from haptic.experiments.contact import run_contact
    from haptic.tele.udp import LinkGuard

    kill_tick = 9000  # 3.6 s: palpating the wall
    p, port = _slave_proc(*(["--lockstep"] if mode == "lockstep" else []))
    orig = UdpLink.step
    guards = []
    orig_guard = LinkGuard.__init__

    killed = []

    def step(self, k):
        if k == kill_tick and p.poll() is None:
            killed.append(time.monotonic())
            p.kill()
            p.wait()
        return orig(self, k)

    def guard_init(self, master, link):
        guards.append(self)
        orig_guard(self, master, link)

    monkeypatch.setattr(UdpLink, "step", step)
    monkeypatch.setattr(LinkGuard, "__init__", guard_init)
    logs = []
    ttl_ms = 400.0
    try:
        with pytest.raises(LinkDown) as exc:
            run_contact("pd_sm", "wall", slave_url=f"udp://127.0.0.1:{port}?ttl_ms={ttl_ms:g}", on_log=logs.append)
    finally:
        _stop(p)
    msg = str(exc.value)
    assert f"slave link udp://127.0.0.1:{port} down" in msg and "master motors off (0 N)" in msg, msg
    log = logs[0]
    f = log.f_act  # what the master's actuators applied
    if mode == "lockstep":
        assert log.n_ticks == kill_tick + 2  # the tick that waited for the dead slave, then the one at zero
    else:
        assert log.n_ticks > kill_tick  # real time: the ticks of one TTL on held data, then zero
    assert np.all(f[-1] == 0.0), f[-1]
    assert log.f_r[kill_tick - 1, 0] != 0.0  # in contact with the wall
    g = guards[-1]
    # the link goes down 5 ms (TTL_MARGIN_S at 400 ms: 8 ms) before one TTL after the slave's last
    # message and the next actuation is ~0.2 ms later, so both are <= TTL (python -m
    # haptic.experiments.tele_compare --kill-at-tick prints them); the 50 ms of slack are for a shared machine
    # that may not run this process for a while (no code can bound that)
    assert g.zeroed_after_s is not None and g.zeroed_after_s <= ttl_ms * 1e-3 + 0.05, g.zeroed_after_s
    assert g.zeroed_at_s - killed[0] <= ttl_ms * 1e-3 + 0.05


def test_killing_the_slave_process_during_haptic_contact_exits_1_naming_the_link():
    """The same from the command line: ``haptic contact --slave`` exits 1, its last line names the link."""
    p, port = _slave_proc("--lockstep")
    m = subprocess.Popen([sys.executable, "-m", "haptic", "contact", "--env", "wall", "--mode", "pd_sm", "--quiet",
                          "--slave", f"udp://127.0.0.1:{port}?ttl_ms=400"], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()  # the session line: the run has begun (it lasts 20001 ticks)
        assert "session 0x" in line, line
        time.sleep(4.0)  # ~3.6 s of the 8 s run: pushing the wall (the assertions hold whenever it dies)
        p.kill()
        out, err = m.communicate(timeout=120)
    finally:
        if m.poll() is None:
            m.kill()
        _stop(p)
    assert m.returncode == 1, (out, err)
    last = err.strip().splitlines()[-1]
    assert "the run ended on a slave link fault" in last and f"slave link udp://127.0.0.1:{port} down" in last
    assert "master motors off (0 N)" in last and "Traceback" not in err


# ------------------------------------------------------------------------------------------ hostile peers
def _station_state(srv: SlaveServer) -> tuple:
    s = srv.session
    st = s.station
    return (st.slave.data.qpos.tolist(), st.slave.data.ctrl.tolist(), st.port.seq_in, st.port.dx.tolist(), s.tick,
            s.last_down, s.epoch, s.down_ch.stats(), s.up_ch.stats(), s.token)


def test_hostile_datagrams_leave_the_station_unchanged():
    """Garbage, a foreign token, a replayed DOWN, an old epoch, a seq jump, NaN, a replayed RESET and a
    stranger's HELLO: none of them moves the slave, steps it, or skews a counter the next DOWN relies on."""
    with SlaveServer(port=0, lockstep=True) as srv:
        link = _link(srv.port)
        link.reset()
        for k in range(50):
            link.receive(k)
            d = new_down(k)
            d[4] = 2e-4 * k
            link.send(k, d)
            link.step(k)
        s = srv.session
        addr, tok = s.addr, s.token
        with srv._lock:
            before = _station_state(srv)
            stranger = ("127.0.0.1", 1)
            d49 = new_down(49)
            good = lambda seq, **kw: tp.encode_down(seq, 0, epoch=kw.get("epoch", 1), values=kw.get("v", new_down(seq)),
                                                    session=kw.get("session", tok))
            nan = bytearray(good(50))
            struct.pack_into("<d", nan, 24 + 8 + 8 * 4, math.nan)
            nan[-4:] = struct.pack("<I", zlib.crc32(bytes(nan[:-4])))
            hostile = [
                (b"", addr), (b"\x00" * 300, addr), (b"SL" + bytes(400), addr), (bytes(np.random.default_rng(1).bytes(308)), addr),
                (good(50, session=tok ^ 1), addr),  # wrong token
                (good(50), stranger),  # right token, other address
                (good(48, v=d49), addr),  # a replayed older DOWN ... its own tick is 49: decode drops it
                (good(48), addr),  # a replay of an old seq
                (good(50, epoch=0), addr), (good(50, epoch=7), addr),  # other epochs
                (good(5000), addr),  # a seq jump
                (bytes(nan), addr),  # NaN with a valid CRC
                (tp.encode_control(9, 0, tp.ControlOp.RESET, nonce=0, epoch=2, session=tok), addr),  # nonce 0
                (tp.encode_control(9, 0, tp.ControlOp.RESET, nonce=5, epoch=5, session=tok), addr),  # epoch skip
                (tp.encode_control(9, 0, tp.ControlOp.BYE, nonce=5, epoch=0, session=tok), addr),  # old-epoch BYE
                (tp.encode_hello(0, 0, nonce=99, environment=0, ttl_us=1000, dt_s=DT, alpha_p=1e-4, alpha_p_rot=1e-3,
                                 alpha_f=1.0, alpha_f_rot=1.0, architecture="position-force"), stranger),  # BUSY
                (tp.encode_up(0, 0, epoch=1, ack=0, slave_tick=0, session=tok), addr),  # a slave's message
            ]
            c0 = dict(srv.counters)
            for data, a in hostile:
                srv.handle(data, a)
            after = _station_state(srv)
            c1 = srv.counters
        assert after == before
        assert srv.session is not None and srv.session.token == tok
        assert c1["steps"] == c0["steps"] and c1["corrupt"] > c0["corrupt"] and c1["foreign"] >= c0["foreign"] + 2
        assert c1["stale_epoch"] == c0["stale_epoch"] + 2 and c1["seq_jumps"] == c0["seq_jumps"] + 1
        assert c1["refused_hellos"] == c0["refused_hellos"] + 1 and c1["replayed_controls"] == c0["replayed_controls"] + 3
        # and the session goes on: the next DOWN is stepped as if nothing had happened
        link.receive(50)
        link.send(50, new_down(50))
        link.step(50)
        assert srv.session.tick == 51 and not link.down
        link.close()


def test_a_hostile_slave_never_drives_the_master_and_the_link_ends_in_link_down():
    """A fake slave that grants the session and answers with an absurd force (1e6 N), a tick from the
    future or NaN: the master drops every such answer and the link goes down within its TTL."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    port = sock.getsockname()[1]
    import threading

    stop = threading.Event()
    sent = []

    def fake():
        i = 0
        while not stop.is_set():
            try:
                data, addr = sock.recvfrom(4096)
            except socket.timeout:
                continue
            pkt, _ = tp.decode(data)
            if isinstance(pkt, tp.Hello):
                sock.sendto(tp.encode_info(0, 0, hello_nonce=pkt.nonce, lockstep=True, rate_hz=2500.0, ttl_us=pkt.ttl_us,
                                           session_timeout_us=1_000_000, session=77), addr)
            elif isinstance(pkt, tp.Control):
                up = new_up(0)
                kind = i % 3
                if kind == 0:
                    up[4] = 1e6  # f_rm far beyond the 20 N limiter
                elif kind == 1:
                    up[0] = 1e9  # a tick from the future: it would make the port ignore every real one
                i += 1
                data = tp.encode_up(i, 0, epoch=pkt.epoch, ack=tp.ACK_RESET, slave_tick=0, ups=[up], session=77)
                if kind == 2:  # NaN, CRC recomputed
                    b = bytearray(data)
                    struct.pack_into("<d", b, 24 + 16 + 8 * 5, math.nan)
                    b[-4:] = struct.pack("<I", zlib.crc32(bytes(b[:-4])))
                    data = bytes(b)
                sent.append(kind)
                sock.sendto(data, addr)

    t = threading.Thread(target=fake, daemon=True)
    t.start()
    try:
        link = _link(port, url=f"udp://127.0.0.1:{port}?ttl_ms=300&connect_timeout_ms=600")
        with pytest.raises(LinkDown, match=rf"slave link udp://127.0.0.1:{port} down: no answer to the RESET"):
            link.reset()
        assert link.down and link.counters["rx_ups"] == 0
        assert link.counters["bad_values"] >= 2 and link.counters["corrupt"] >= 1 and set(sent) == {0, 1, 2}
        assert link.receive(0) == []  # nothing ever reaches the master's port
    finally:
        stop.set()
        t.join(2)
        sock.close()


# ------------------------------------------------------------------------------------------ TTL at the slave
def test_a_silent_master_makes_the_real_time_slave_hold_then_rest():
    """Real-time slave, TTL 100 ms: the master moves the servo 20 um and falls silent; the slave
    holds its last reference beyond one TTL, goes back to rest beyond two (the epoch is over: its DOWNs
    are dropped), and the session expires (here after 1 s)."""
    events = []
    srv = SlaveServer(port=0, session_timeout_s=1.0)
    srv.on_event = events.append
    srv.start()
    try:
        link = _link(srv.port, url=f"udp://127.0.0.1:{srv.port}?ttl_ms=100")
        link.reset()
        for k in range(500):  # 0.2 s at 2.5 kHz, paced by the link
            link.receive(k)
            d = new_down(k)
            d[4] = min(k, 200) * 1e-3  # 0.2 m on the master -> 20 um on the slave
            link.send(k, d)
            link.step(k)

        def wait_for(pred, what, timeout=10.0):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                with srv._lock:
                    if pred():
                        return
                time.sleep(0.01)
            raise AssertionError(f"{what}; events {events}")

        s = srv.session
        wait_for(lambda: s.hold, "no HOLD after the master fell silent")
        with srv._lock:
            x_hold = s.station.slave.data.qpos[0]
            ref_hold = list(s.station.port.dx)
        assert ref_hold[0] == pytest.approx(0.2) and x_hold > 1e-5
        wait_for(lambda: s.rest, "no REST after twice the TTL")
        wait_for(lambda: abs(s.station.slave.data.qpos[0]) < 1e-6, "the servo did not go back to rest")
        with srv._lock:
            n = s.tick
        srv.handle(tp.encode_down(500, 0, epoch=link.epoch, values=new_down(500), session=s.token), s.addr)
        assert srv.counters["stale_epoch"] >= 1  # the epoch is over
        wait_for(lambda: srv.session is None, "the session did not expire")
        assert any("holds its last reference" in e for e in events) and any("back to rest" in e for e in events)
        assert n > 500
    finally:
        srv.stop()


def test_slave_help_documents_every_option_with_its_default(capsys):
    from haptic.cli import build_parser

    assert main(["slave", "--help"]) == 0
    text = capsys.readouterr().out
    assert "``" not in text and "docs/slave-protocol.md" in text
    for action in build_parser().subcommands["slave"]._actions:
        if action.option_strings and action.dest != "help":
            assert action.help, action.option_strings
            if action.default not in (None, False):
                opt = action.option_strings[0]
                m = re.search(rf"\n  {re.escape(opt)}\b.*?(?=\n  -|\Z)", text, re.S)
                assert m and "default" in m.group(0), f"slave {opt}: default not shown"


def test_ctrl_c_mid_run_says_bye_and_leaves_the_outputs_as_they_were(tmp_path, monkeypatch, capsys):
    """Ctrl-C in ``haptic contact --slave``: exit 130, the slave told (BYE: it goes to rest at once, not
    after a TTL), and an existing --json file untouched."""
    events = []
    with SlaveServer(port=0, lockstep=True) as srv:
        srv.on_event = events.append
        orig = UdpLink.step

        def step(self, k):
            if k == 300:
                raise KeyboardInterrupt
            return orig(self, k)

        monkeypatch.setattr(UdpLink, "step", step)
        out = tmp_path / "c.json"
        out.write_text("an earlier record\n")
        rc = main(["contact", "--env", "wall", "--mode", "pd", "--quiet", "--json", str(out),
                   "--slave", f"udp://127.0.0.1:{srv.port}"])
        deadline = time.monotonic() + 5
        while srv.session is not None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rc == 130 and srv.session is None
    assert any("ended by the master (BYE)" in e for e in events), events
    assert out.read_text() == "an earlier record\n"


def test_message_values_beyond_1e9_are_refused_by_the_parser():
    d = new_down(4)
    d[4] = 2e9
    assert tp.decode(tp.encode_down(4, 0, epoch=1, values=d, session=1)) == (None, "range")
    u = new_up(4)
    u[10] = -3e9
    assert tp.decode(tp.encode_up(4, 0, epoch=1, ack=3, slave_tick=4, ups=[u], session=1)) == (None, "range")


def test_arch_params_designed_for_the_slaves_declared_channel():
    """``arch_params=f(round_trip_s)``: the link asks the slave what it injects (a probe, no session)
    and sends ``f`` of its round trip; the slave's port is built with exactly those parameters."""
    seen = []

    def design(rt_s):
        seen.append(rt_s)
        return {}

    with SlaveServer(port=0, lockstep=True, delay_ms=14.0) as srv:
        link = _link(srv.port, arch_params=design)
        link.connect()
        assert seen == [pytest.approx(0.014)] and srv.counters["probes"] == 1 and srv.counters["sessions"] == 1
        link.reset()
        link.close()


def test_a_refused_handshake_exits_2_in_one_line_naming_the_reason(capsys):
    """``haptic contact --slave`` to a keyed slave without the key: REFUSE AUTH, said in one line, exit 2."""
    with SlaveServer(port=0, lockstep=True, key=KEY) as srv:
        rc = main(["contact", "--env", "wall", "--mode", "pd", "--quiet", "--slave", f"udp://127.0.0.1:{srv.port}"])
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("haptic contact: runs")]
    assert rc == 2 and len(lines) == 1, err
    assert f"slave link udp://127.0.0.1:{srv.port} refused the session (AUTH)" in lines[0] and "Traceback" not in err
