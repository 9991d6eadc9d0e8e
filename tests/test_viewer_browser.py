"""End to end: ``haptic serve`` in headless Debian chromium (Playwright, software WebGL).

Needs ``apt-get install chromium`` and the ``playwright`` Python package; never ``playwright
install``. Skipped when either is missing. The tests share one server and run in file order:
the first page becomes the controller, the second a spectator, then the first disconnects
mid-drag.

``HAPTIC_SCREENSHOT=docs/screenshot-serve.png pytest -m browser`` also saves the README picture.
"""

from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest

pytestmark = pytest.mark.browser

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    pytest.skip("Debian chromium not installed (apt-get install chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")

from viewer.cli import BROWSER_ARGS, make_server  # noqa: E402
from viewer.server import ViewerServer  # noqa: E402
from viewer.session import col  # noqa: E402

# Small: software WebGL (SwiftShader) cost grows with the canvas, and CI machines are small.
VIEWPORT = {"width": 960, "height": 600}
#: Pixels of the force-felt plot's canvas, as the page drew them.
_FELT_PLOT_JS = "() => { const c = document.querySelectorAll('.uplot canvas')[2]; return c ? c.toDataURL() : ''; }"

# Screen positions of the gizmo's meshes, projected with the page's own camera. The gizmo's
# invisible meshes are the drag targets of its axis arrows; the visible cones are coloured per axis.
_GIZMO_MESHES_JS = """() => {
  const m = window.__viserMutable; const g = m.nodeRefFromName['/operator/hand_gizmo'];
  if (!g) return null;
  const r = m.canvas.getBoundingClientRect(); const out = [];
  g.traverse(o => {
    if (o.type !== 'Mesh' || !o.geometry) return;
    o.geometry.computeBoundingSphere();
    const v = o.geometry.boundingSphere.center.clone(); o.localToWorld(v); v.project(m.camera);
    const c = o.material && o.material.color ? o.material.color.getHexString() : '';
    out.push({color: c, visible: o.visible, xy: [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height]});
  });
  return out;
}"""


def _wait(predicate, timeout_s: float = 15.0, what: str = "condition"):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _open(browser, url: str):
    # One context (window) per client: a background tab gets no animation frames, and viser applies
    # its messages in animation frames.
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.goto(url)
    page.wait_for_function(
        "() => window.__viserMutable && window.__viserMutable.nodeRefFromName['/master']", timeout=30_000
    )
    return page


def _x_arrow(page):
    """(start, unit direction) on screen for a drag of the gizmo's x arrow."""
    page.mouse.move(5, VIEWPORT["height"] - 5)  # un-hover: a hovered arrow changes colour
    page.wait_for_function(
        f"() => {{ const m = ({_GIZMO_MESHES_JS})(); return m && m.some(x => x.visible && x.color === 'ff2060'); }}",
        timeout=10_000,
    )
    meshes = page.evaluate(_GIZMO_MESHES_JS)
    assert meshes, "gizmo not in this page's scene"
    red = next(m for m in meshes if m["visible"] and m["color"] == "ff2060")
    hit = min((m for m in meshes if not m["visible"]), key=lambda m: np.hypot(*np.subtract(m["xy"], red["xy"])))
    start = np.array(hit["xy"])
    d = np.subtract(red["xy"], hit["xy"])
    return start, d / np.linalg.norm(d)


def _felt_window(session, n: int = 2500, name: str = "f_o") -> np.ndarray:
    _, rows = session.ring.latest(n)
    return rows[:, col(name)]


@pytest.fixture(scope="module")
def served():
    # PD without compensation: dragging needs a clearly felt force (~0.1-1 N) for the plot check.
    session, srv = make_server(port=0, mode="pd")
    srv.start()
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=BROWSER_ARGS)
        state = {"srv": srv, "session": session, "browser": browser, "url": f"http://127.0.0.1:{srv.port}/"}
        try:
            yield state
        finally:
            browser.close()
            srv.close()


def test_scene_renders_and_drag_moves_joystick(served):
    srv, session = served["srv"], served["session"]
    page = _open(served["browser"], served["url"])
    served["page1"] = page
    _wait(lambda: len(srv.client_roles()) == 1, what="first client")
    page.wait_for_function("() => window.__viserMutable.nodeRefFromName['/operator/hand_gizmo']", timeout=20_000)
    # The browser renders the 3-D scene: ask it for a frame (viser get_render) and check pixels.
    (client,) = srv.server.get_clients().values()
    img = client.get_render(240, 320, transport_format="png", timeout=30.0)
    rgb, alpha = img[..., :3].astype(int), img[..., 3]
    drawn = (alpha > 0) & (np.abs(rgb - 255).sum(axis=-1) > 60)  # opaque, not the white background
    assert drawn.mean() > 0.01, f"blank render: {drawn.mean():.4f} of the pixels drawn"
    assert len(np.unique(rgb[drawn].reshape(-1, 3) // 32, axis=0)) >= 4  # several colours (geoms)
    # The canvas itself is not blank either.
    shot = page.locator("canvas").first.screenshot()
    assert len(shot) > 5_000

    before_plot = page.evaluate(_FELT_PLOT_JS)
    assert before_plot
    x0 = float(session.ring.latest(1)[1][-1, col("x_m")][0])
    start, d = _x_arrow(page)
    page.mouse.move(*start)
    page.mouse.down()
    for k in range(1, 16):
        page.mouse.move(*(start + d * 3 * k))
        time.sleep(0.04)
    _wait(lambda: srv.drag_updates >= 5, what="gizmo drag events")
    time.sleep(0.5)
    felt = _felt_window(session)
    page.mouse.up()
    x1 = float(session.ring.latest(1)[1][-1, col("x_m")][0])
    assert abs(x1 - x0) > 0.01, f"joystick did not move: x {x0:.4f} -> {x1:.4f} m"
    assert np.abs(felt[:, 0]).max() > 0.01, "no operator force felt while dragging"
    # The force-felt plot (sent to every client) shows it, and the page redrew it.
    plot_data = srv.plot_felt.data
    assert np.abs(np.asarray(plot_data[1])).max() > 0.01
    _wait(lambda: page.evaluate(_FELT_PLOT_JS) != before_plot, what="force plot redraw")
    # The drag ended without "hold": the hand let go, zero operator force.
    _wait(lambda: session.hand_target_m is None, what="release at drag end")

    shot_path = os.environ.get("HAPTIC_SCREENSHOT")
    if shot_path:
        session.reset()
        session.update_config(mode="pd_sm")
        time.sleep(0.5)
        session.run_script("spiral")
        page.set_viewport_size({"width": 1280, "height": 800})
        time.sleep(5.5)
        page.evaluate("() => document.querySelectorAll('.mantine-Notification-root').forEach(e => e.remove())")
        page.get_by_text("Force felt per axis").first.scroll_into_view_if_needed()
        time.sleep(1.0)
        page.screenshot(path=shot_path)
        page.set_viewport_size(VIEWPORT)
        session.run_script(None)
        session.update_config(mode="pd")
        time.sleep(0.3)


def test_second_client_is_view_only(served):
    srv, session = served["srv"], served["session"]
    page2 = _open(served["browser"], served["url"])
    served["page2"] = page2
    _wait(lambda: len(srv.client_roles()) == 2, what="second client")
    roles = srv.client_roles()
    assert sorted(roles.values()) == ["controller", "spectator"]
    page2.get_by_text("Watching").first.wait_for(timeout=10_000)
    spiral = page2.get_by_role("button", name="Run spiral")
    assert spiral.is_disabled()
    spiral.click(force=True)  # a spectator's click changes nothing
    time.sleep(0.3)
    assert session.script is None
    assert page2.evaluate("() => !window.__viserMutable.nodeRefFromName['/operator/hand_gizmo']")
    # The first client still holds control.
    assert served["page1"].get_by_role("button", name="Run spiral").is_enabled()


def test_disconnect_mid_drag_leaves_zero_operator_force(served):
    srv, session = served["srv"], served["session"]
    page1, page2 = served["page1"], served["page2"]
    page1.bring_to_front()
    time.sleep(0.3)  # let the gizmo settle back on the handle
    start, d = _x_arrow(page1)
    page1.mouse.move(*start)
    page1.mouse.down()
    for k in range(1, 12):
        page1.mouse.move(*(start - d * 3 * k))
        time.sleep(0.04)
    _wait(lambda: session.hand_target_m is not None, what="drag in progress")
    _wait(lambda: np.abs(_felt_window(session, 50)).max() > 1e-3, what="force during drag")
    page1.close()  # no mouse-up: the client vanishes mid-drag
    _wait(lambda: len(srv.client_roles()) == 1, what="disconnect seen by the server")
    assert session.hand_target_m is None
    time.sleep(0.1)
    felt = _felt_window(session, 100, "f_hand")  # the hand's wrench on the grip, the last 40 ms
    assert np.all(felt == 0.0), f"operator force after disconnect: {np.abs(felt).max()} N"
    # Control passed to the remaining client.
    assert list(srv.client_roles().values()) == ["controller"]
    page2.get_by_text("You hold control").first.wait_for(timeout=10_000)


def test_refuses_non_loopback_bind(served):
    with pytest.raises(ValueError, match="loopback"):
        ViewerServer(served["session"], host="0.0.0.0", port=0)
    assert served["srv"].server.get_host() == "127.0.0.1"
