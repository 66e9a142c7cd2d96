"""The operator's page: the live view with the target drawn on it; click and drag a circle
to lock a target (the endoscopists' preferred way in source C), buttons for release and
e-stop. One static page, no dependencies; it polls /frame.jpg and /status."""

from __future__ import annotations

import cv2

from endolock.types import TrackStatus

COLOURS = {TrackStatus.TRACKING: (80, 220, 80), TrackStatus.REJECTED: (0, 200, 255), TrackStatus.LOST: (60, 60, 255)}


def render_view(frame, observation, quality: int = 80) -> bytes:
    image = frame.image.copy() if frame.image.ndim == 3 else cv2.cvtColor(frame.image, cv2.COLOR_GRAY2BGR)
    if observation is not None:
        colour = COLOURS.get(observation.status, (255, 255, 255))
        centre = (int(round(observation.x_px)), int(round(observation.y_px)))
        cv2.circle(image, centre, max(1, int(round(observation.radius_px))), colour, 2, cv2.LINE_AA)
        cv2.drawMarker(image, centre, colour, cv2.MARKER_CROSS, 12, 1, cv2.LINE_AA)
        cv2.putText(image, observation.status.value, (centre[0] + 8, centre[1] - 8),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return data.tobytes() if ok else b""


PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>endolock</title>
<style>
 body { font: 14px system-ui, sans-serif; background: #111; color: #ddd; margin: 1em; }
 #view { position: relative; display: inline-block; cursor: crosshair; }
 #view img, #view canvas { display: block; }
 #view canvas { position: absolute; left: 0; top: 0; }
 button { font-size: 15px; margin-right: .5em; padding: .4em 1em; }
 #estop { background: #c00; color: #fff; font-weight: bold; }
 #status { font-family: monospace; white-space: pre; margin-top: .5em; }
</style></head>
<body>
<h1>endolock</h1>
<p>Click on the target and drag out its circle to lock it.</p>
<div id="view"><img id="frame" alt="live view"><canvas id="draw"></canvas></div>
<p><button id="release">Release</button><button id="estop">E-STOP</button><button id="clear">Clear e-stop</button></p>
<div id="status">connecting…</div>
<script>
const img = document.getElementById('frame'), cv = document.getElementById('draw'), ctx = cv.getContext('2d');
let drag = null;
function post(path, body) { return fetch(path, {method: 'POST', body: JSON.stringify(body || {})}); }
function refresh() {
  const next = new Image();
  next.onload = () => { img.src = next.src; cv.width = next.naturalWidth; cv.height = next.naturalHeight; setTimeout(refresh, 80); };
  next.onerror = () => setTimeout(refresh, 500);
  next.src = '/frame.jpg?t=' + Date.now();
}
function poll() {
  fetch('/status').then(r => r.json()).then(s => {
    document.getElementById('status').textContent = JSON.stringify(s, null, 1);
  }).catch(() => {}).finally(() => setTimeout(poll, 250));
}
function at(e) { const r = cv.getBoundingClientRect(); return [e.clientX - r.left, e.clientY - r.top]; }
cv.onmousedown = e => { drag = {c: at(e), r: 0}; };
cv.onmousemove = e => {
  if (!drag) return;
  const p = at(e); drag.r = Math.hypot(p[0] - drag.c[0], p[1] - drag.c[1]);
  ctx.clearRect(0, 0, cv.width, cv.height); ctx.strokeStyle = '#4cf'; ctx.lineWidth = 2;
  ctx.beginPath(); ctx.arc(drag.c[0], drag.c[1], drag.r, 0, 2 * Math.PI); ctx.stroke();
};
cv.onmouseup = () => {
  if (drag && drag.r >= 3) post('/lock', {x_px: drag.c[0], y_px: drag.c[1], radius_px: drag.r});
  drag = null; ctx.clearRect(0, 0, cv.width, cv.height);
};
document.getElementById('release').onclick = () => post('/release');
document.getElementById('estop').onclick = () => post('/estop');
document.getElementById('clear').onclick = () => post('/estop/clear');
refresh(); poll();
</script>
</body></html>
"""
