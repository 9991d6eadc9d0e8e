"""``haptic serve --host 0.0.0.0``: beyond loopback the page needs its token (seeded random guesses fail).

A hostile browser (a raw websocket client speaking viser's subprotocol) that connects without the
token, with a wrong one, or with random guesses is closed before the server sends it anything and
never gets a role; the URL the server prints carries the real address and the token, and a client
using that token gets the page.
"""

from __future__ import annotations

import asyncio
import ipaddress
import time

import numpy as np
import pytest

websockets = pytest.importorskip("websockets")
viser = pytest.importorskip("viser")

from viewer.cli import make_server  # noqa: E402


@pytest.fixture(scope="module")
def remote():
    session, srv = make_server(host="0.0.0.0", port=0, mode="pd")
    srv.start()
    try:
        yield srv
    finally:
        srv.close()


async def _connect(port: int, path: str, listen_s: float = 1.5):
    """Open ws://127.0.0.1:port<path>; return (messages received, close code or None if still open)."""
    uri = f"ws://127.0.0.1:{port}{path}"
    got = 0
    async with websockets.connect(uri, subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10) as ws:
        end = time.monotonic() + listen_s
        try:
            while time.monotonic() < end:
                await asyncio.wait_for(ws.recv(), timeout=max(end - time.monotonic(), 0.01))
                got += 1
        except asyncio.TimeoutError:
            return got, None
        except websockets.exceptions.ConnectionClosed as exc:
            return got, exc.rcvd.code if exc.rcvd else None
    return got, None


def test_url_shows_the_real_address_and_the_token(remote):
    assert remote.token and len(remote.token) >= 20
    assert remote.url.endswith(f"/?websocket=ws://{remote.url.split('//')[1].split('/')[0]}/{remote.token}")
    host = remote.url.split("//")[1].rsplit(":", 1)[0].strip("[]")
    assert host not in ("0.0.0.0", "::"), "the banner shows an address a browser can open"
    try:
        assert not ipaddress.ip_address(host).is_unspecified
    except ValueError:
        pass  # no route on this machine: the host name is shown instead


def test_connections_without_the_right_token_are_closed_before_anything_is_sent(remote):
    rng = np.random.default_rng(99)
    alphabet = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_"
    guesses = ["/", "", "/" + remote.token[:-1], "/" + remote.token + "x", "/" + remote.token.upper()]
    guesses += ["/" + "".join(rng.choice(list(alphabet), size=len(remote.token))) for _ in range(5)]
    for path in guesses:
        got, code = asyncio.run(_connect(remote.port, path or "/"))
        assert code == 4401 and got == 0, (path, got, code)
    assert remote.rejected_clients >= len(guesses)
    assert remote.controller_id is None and not remote.client_roles(), "no rejected client holds a role"


def test_the_printed_token_gets_the_page(remote):
    got, code = asyncio.run(_connect(remote.port, "/" + remote.token, listen_s=1.0))
    assert code is None and got > 0, (got, code)


def test_loopback_needs_no_token():
    session, srv = make_server(port=0, mode="pd")
    try:
        assert srv.token is None and srv.url == f"http://127.0.0.1:{srv.port}/"
    finally:
        srv.close()


def test_viser_is_the_version_the_token_check_was_tested_on():
    """The token check reads viser's private websocket server: pyproject pins the version it was
    tested on, and the installed one is that version."""
    import re
    from pathlib import Path

    pin = re.search(r'"viser==([\d.]+)"', (Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())
    assert pin, "pyproject.toml must pin viser exactly (viewer/server.py ViewerServer._require_token)"
    assert viser.__version__ == pin.group(1)


def test_the_token_check_fails_closed_without_viser_internals():
    """A viser without the internals the check uses: the server refuses to start beyond loopback
    instead of serving without a token check."""
    from types import SimpleNamespace

    from viewer.server import ViewerServer

    fake = SimpleNamespace(server=SimpleNamespace(_websock_server=object()))
    with pytest.raises(RuntimeError, match="token check"):
        ViewerServer._require_token(fake, "tok")
