"""The operator's API against a running loop (real clock, loopback, bounded in time)."""

import json
import threading
import urllib.error
import urllib.request

import pytest
from _poll import poll

from endolock.api import OperatorAPI
from endolock.config import default_config
from endolock.demo import with_overrides
from endolock.operator import OperatorMailbox
from endolock.service import build


def _post(base, path, body=None):
    data = json.dumps(body or {}).encode()
    req = urllib.request.Request(base + path, data=data, method="POST", headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def _get(base, path):
    with urllib.request.urlopen(base + path, timeout=10) as r:
        return json.loads(r.read())


def _until(cond, timeout=30.0):  # generous: CI machines are shared and noisy
    value = poll(cond, timeout)
    assert value, "not reached in time"
    return value


@pytest.fixture
def service():
    cfg = with_overrides(default_config(), seconds=30.0)
    asm = build(cfg, realtime=True, pick_target=lambda frame: None)  # no target until the operator says
    mailbox = OperatorMailbox()
    asm.system.mailbox = mailbox
    asm.loop.observers.append(lambda t: mailbox.publish(asm.system.status(t)))
    asm.loop.observers.append(lambda t: mailbox.publish_view(asm.system.frame, asm.system.observation))
    api = OperatorAPI(mailbox).start()
    runner = threading.Thread(target=lambda: asm.loop.run(duration_s=30.0, stop=mailbox.stop), daemon=True)
    runner.start()
    host, port = api.address
    yield f"http://{host}:{port}", asm, mailbox
    mailbox.stop.set()
    runner.join(timeout=5)
    api.close()
    asm.close()


@pytest.mark.timeout(120)
def test_lock_estop_clear_and_stop_through_the_api(service):
    base, asm, mailbox = service
    assert _until(lambda: _get(base, "/status").get("state") == "idle")
    tx, ty = asm.scope.target_px(asm.clock.now_ns())
    assert _post(base, "/lock", {"x_px": tx, "y_px": ty, "radius_px": 30})[0] == 202
    status = _until(lambda: (s := _get(base, "/status"))["state"] == "locked" and s["target"] and s)
    assert status["target"]["status"] in ("tracking", "rejected")
    assert _post(base, "/estop")[0] == 202
    _until(lambda: _get(base, "/status")["state"] == "e-stop")
    assert asm.system.driver.enabled is False
    assert _post(base, "/estop/clear")[0] == 202
    _until(lambda: _get(base, "/status")["state"] == "idle")
    assert asm.system.driver.enabled is True
    assert _post(base, "/stop")[0] == 202
    _until(lambda: mailbox.stop.is_set())


@pytest.mark.timeout(120)
def test_bad_requests_are_refused_with_a_reason(service):
    base, asm, _ = service
    assert _post(base, "/lock", {"x_px": "left", "y_px": 1, "radius_px": 3}) == (400, {"error": "x_px: expected a number, got 'left'"})
    assert _post(base, "/lock", {"x_px": 1, "y_px": 1, "radius_px": 0})[0] == 400
    assert _post(base, "/nowhere")[0] == 404
    req = urllib.request.Request(base + "/lock", data=b"{not json", method="POST")
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req, timeout=10)
    assert err.value.code == 400
    assert _post(base, "/lock", {"x_px": 5000, "y_px": 1, "radius_px": 3})[0] == 202
    _until(lambda: "outside" in _get(base, "/status")["notice"])
    assert asm.system.locked is False


@pytest.mark.timeout(120)
def test_the_operator_page_and_the_live_view(service):
    import cv2
    import numpy as np

    base, asm, _ = service
    with urllib.request.urlopen(base + "/", timeout=10) as r:
        page = r.read().decode()
    assert "<canvas" in page and "/lock" in page and "estop" in page
    jpeg = _until(lambda: _fetch_frame(base))
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (480, 640, 3)


def _fetch_frame(base):
    try:
        with urllib.request.urlopen(base + "/frame.jpg", timeout=10) as r:
            return r.read()
    except urllib.error.HTTPError:
        return None  # 503 until the first frame arrives
