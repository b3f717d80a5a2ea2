"""``report.html``: one self-contained page (no network needed to open it) about a run.

It shows an interactive 3D view of the cameras, the floor and every person's skeleton with a
frame slider (plotly, its JavaScript embedded), reprojection overlays of a few frames per
camera, the calibration quality per camera, the scores against ground truth when there are
any, and the stage timings.
"""

from __future__ import annotations

import base64
import html
import json
import logging
from pathlib import Path

import cv2
import numpy as np

from .camera import Camera
from .errors import DataError
from .io.atomic import write_text
from .io.session import Session
from .overlay import person_color, reprojection_picture, skeleton_edges
from .poses import Poses3D
from .skeleton import richest_skeleton

log = logging.getLogger(__name__)

MAX_FRAMES = 300  # frames kept for the 3D slider (evenly spaced beyond this)
OVERLAY_FRAMES = 3  # frames with reprojection overlays
OVERLAY_WIDTH = 480
PLOT_ID = "view3d"


def _segments(joints: np.ndarray) -> list[float | None]:
    """x, y or z of a (17,) COCO-17 or (26,) HALPE_26 coordinate row (the feet too) as line segments
    separated by None (plotly's gaps)."""
    out: list[float | None] = []
    for a, b in skeleton_edges(len(joints)):
        if np.isfinite(joints[[a, b]]).all():
            out += [round(float(joints[a]), 4), round(float(joints[b]), 4), None]
    return out


def _frame_data(poses: Poses3D, persons: np.ndarray, frames: np.ndarray) -> list[dict]:
    """Per shown frame, per person: the x, y, z segment lists of its skeleton."""
    out = []
    for t in frames:
        per = {"x": [], "y": [], "z": []}
        for pid in persons:
            k = np.nonzero(poses.ids[t] == pid)[0]
            joints = poses.joints[t, k[0]] if len(k) else np.full(poses.joints.shape[2:], np.nan)
            for axis, name in enumerate("xyz"):
                per[name].append(_segments(joints[:, axis]))
        out.append(per)
    return out


def _camera_traces(cameras: list[Camera], size: float) -> list[dict]:
    centres = np.array([c.center for c in cameras])
    ahead = np.array([c.center + size * c.pose.R[2] for c in cameras])
    lines = {a: [v for c, f in zip(centres[:, i], ahead[:, i], strict=True) for v in (c, f, None)]
             for i, a in enumerate("xyz")}  # fmt: skip
    return [
        {"type": "scatter3d", "mode": "markers+text", "name": "cameras", "x": centres[:, 0].tolist(),
         "y": centres[:, 1].tolist(), "z": centres[:, 2].tolist(), "text": [c.name for c in cameras],
         "marker": {"size": 4, "color": "black"}},
        {"type": "scatter3d", "mode": "lines", "name": "viewing directions", "line": {"color": "black"}, **lines},
    ]  # fmt: skip


def _extent(joints: np.ndarray, chunk: int = 256) -> tuple[np.ndarray, np.ndarray] | None:
    """Least and greatest x, y (2,) of the joints (T, K, J, 3) with both finite, ``chunk`` frames at a time
    (None when there are none)."""
    lows, highs = [], []
    for lo in range(0, len(joints), chunk):
        pts = joints[lo : lo + chunk, ..., :2].reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts):
            lows.append(pts.min(axis=0))
            highs.append(pts.max(axis=0))
    return (np.min(lows, axis=0), np.max(highs, axis=0)) if lows else None


def _floor_trace(poses: Poses3D) -> dict:
    extent = _extent(poses.joints)
    lo, hi = (extent[0] - 0.5, extent[1] + 0.5) if extent is not None else (np.full(2, -2.0), np.full(2, 2.0))
    xs, ys = np.meshgrid(np.linspace(lo[0], hi[0], 2), np.linspace(lo[1], hi[1], 2))
    return {"type": "surface", "name": "floor", "x": xs.tolist(), "y": ys.tolist(), "z": np.zeros_like(xs).tolist(),
            "showscale": False, "opacity": 0.3, "colorscale": [[0, "#b0b0b0"], [1, "#b0b0b0"]]}  # fmt: skip


def _figure(cameras: list[Camera], poses: Poses3D, floor: bool) -> tuple[dict, list[dict], np.ndarray]:
    """Plotly figure (data, layout), per-frame skeleton data and the shown frame indices."""
    shown = np.unique(np.linspace(0, len(poses.frames) - 1, min(MAX_FRAMES, len(poses.frames))).astype(int))
    persons = poses.person_ids()
    span = np.ptp(np.array([c.center for c in cameras]), axis=0).max() if len(cameras) > 1 else 1.0
    data = _camera_traces(cameras, 0.1 * max(span, 1.0)) + ([_floor_trace(poses)] if floor else [])
    frames = _frame_data(poses, persons, shown)
    first = frames[0] if frames else {"x": [], "y": [], "z": []}
    for i, pid in enumerate(persons):
        r, g, b = person_color(int(pid))
        data.append({"type": "scatter3d", "mode": "lines", "name": f"person {int(pid)}",
                     "line": {"width": 6, "color": f"rgb({r},{g},{b})"},
                     "x": first["x"][i], "y": first["y"][i], "z": first["z"][i]})  # fmt: skip
    layout = {"scene": {"aspectmode": "data", "xaxis": {"title": "x (m)"}, "yaxis": {"title": "y (m)"},
                        "zaxis": {"title": "z (m)"}},
              "margin": {"l": 0, "r": 0, "t": 0, "b": 0}, "height": 600, "legend": {"x": 0, "y": 1}}  # fmt: skip
    return {"data": data, "layout": layout}, frames, shown


def _overlay_images(session: Session, cameras: list[Camera], poses: Poses3D, labels: dict) -> list[tuple[str, str]]:
    """(caption, base64 JPEG) of detections and reprojected skeletons for a few frames per camera."""
    if session.load_keypoints_cached() is None:
        return []
    busy = np.argsort(-(poses.ids >= 0).sum(axis=1), kind="stable")[:OVERLAY_FRAMES]
    out = []
    for t in sorted(busy):
        for cam in cameras:
            picture = reprojection_picture(session, cam, int(t), poses, labels, OVERLAY_WIDTH)
            ok, buf = cv2.imencode(".jpg", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 80])
            out.append((f"{cam.name}, frame {int(poses.frames[t])}", base64.b64encode(buf.tobytes()).decode()))
    return out


def _table(rows: list[list], header: list[str]) -> str:
    def cell(v):
        return f"{v:.3f}" if isinstance(v, float) else html.escape(str(v))

    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _calibration_table(report: dict) -> str:
    keys = [("reprojection_rms_px", "reprojection RMS (px)"), ("observations", "observations"),
            ("depth_residual_mm", "depth residual (mm)"), ("icp_accepted", "ICP accepted")]  # fmt: skip
    cams = report.get("cameras", {})
    rows = [[name] + [info.get(k, "-") for k, _ in keys] for name, info in cams.items()]
    return _table(rows, ["camera"] + [label for _, label in keys])


def _checks_banner(report: dict) -> str:
    """A red banner naming every check that is not ok (empty when all are, or none were run)."""
    from .calibration.checks import failures

    checks = report.get("checks")
    if not checks or checks.get("verdict") == "ok":
        return ""
    items = "".join(f"<li>{html.escape(line)}</li>" for line in failures(checks, "doubtful"))
    return (f'<div class="banner" id="checks-banner"><b>Calibration self-checks: {html.escape(checks["verdict"])}'
            f"</b> - do not trust these results without a look:<ul>{items}</ul></div>")  # fmt: skip


def _checks_table(report: dict) -> str:
    checks = report.get("checks")
    if not checks:
        return "<p>No self-checks were recorded.</p>"
    rows = [[f"camera {n}", k, f"{e['value']:.3g}", e["ok"], e["failed"], e["verdict"]]
            for n, c in checks["cameras"].items() for k, e in c["checks"].items()]  # fmt: skip
    rows += [["rig", k, f"{e['value']:.3g}", e["ok"], e["failed"], e["verdict"]]
             for k, e in checks["rig"]["checks"].items()]  # fmt: skip
    return _table(rows, ["scope", "check", "value", "ok bound", "failed bound", "verdict"])


def _metrics_table(metrics: dict) -> str:
    rows = [[k, v] for k, v in metrics.items() if isinstance(v, int | float)]
    return _table(rows, ["metric", "value"]) if rows else "<p>No ground truth: nothing to score against.</p>"


SLIDER_JS = """
const frames = __FRAMES__, shown = __SHOWN__, first = __FIRST__, n = __PERSONS__;
const slider = document.getElementById('frame'), label = document.getElementById('frame-label');
const gd = document.getElementById('__PLOT__');
const idx = Array.from({length: n}, (_, i) => first + i);
function show(i) {
  const f = frames[i];
  label.textContent = 'frame ' + shown[i];
  if (n) Plotly.restyle(gd, {x: f.x, y: f.y, z: f.z}, idx);
}
slider.addEventListener('input', () => show(Number(slider.value)));
show(0);
"""

STYLE = """body{font-family:sans-serif;margin:1.5em;max-width:1200px}table{border-collapse:collapse;margin:.5em 0}
td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}th{background:#eee}
.banner{background:#fdd;border:2px solid #c00;padding:6px 12px;margin:8px 0}
figure{display:inline-block;margin:4px}figcaption{font-size:80%}#frame{width:60%}"""


def build_report(
    session: Session, cameras: list[Camera], poses: Poses3D, calibration_report: dict, metrics: dict,
    labels: dict, timings: dict[str, float],
) -> str:  # fmt: skip
    """The report page as one HTML string (plotly's JavaScript embedded)."""
    try:
        import plotly.io as pio
        from plotly.offline import get_plotlyjs
    except ImportError:
        raise DataError("the report needs plotly: pip install plotly") from None
    shown_skeleton = richest_skeleton(poses.skeleton)  # HALPE_26 when the poses have feet
    if poses.skeleton != shown_skeleton:
        poses = poses.to_skeleton(shown_skeleton)
    floor = calibration_report.get("world", {}).get("frame", "").startswith("floor")
    fig, frames, shown = _figure(cameras, poses, floor)
    div = pio.to_html(fig, include_plotlyjs=False, full_html=False, div_id=PLOT_ID, config={"responsive": True})
    n_persons = len(poses.person_ids())
    js = (SLIDER_JS.replace("__FRAMES__", json.dumps(frames)).replace("__PLOT__", PLOT_ID)
          .replace("__SHOWN__", json.dumps([int(poses.frames[t]) for t in shown]))
          .replace("__FIRST__", str(len(fig["data"]) - n_persons)).replace("__PERSONS__", str(n_persons)))  # fmt: skip
    overlays = "".join(f'<figure><img src="data:image/jpeg;base64,{b64}" width="{OVERLAY_WIDTH}">'
                       f"<figcaption>{html.escape(cap)}</figcaption></figure>"
                       for cap, b64 in _overlay_images(session, cameras, poses, labels))  # fmt: skip
    timing_rows = [[stage, seconds] for stage, seconds in timings.items()]
    world = html.escape(calibration_report.get("world", {}).get("frame", "reference camera"))
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>mvdhpe report: {html.escape(session.root.name)}</title>
<style>{STYLE}</style><script>{get_plotlyjs()}</script></head><body>
<h1>mvdhpe report: {html.escape(str(session.root))}</h1>
{_checks_banner(calibration_report)}
<p>{len(cameras)} cameras, {len(poses.frames)} frames, {n_persons} persons. World frame: {world}.</p>
<h2>Cameras and people in 3D</h2>
<div><input type="range" id="frame" min="0" max="{max(len(shown) - 1, 0)}" value="0" step="1">
<span id="frame-label"></span></div>
{div}
<h2>Detections (thin) and reprojected 3D skeletons (thick)</h2>
<div>{overlays or "<p>No 2D detections in the session.</p>"}</div>
<h2>Calibration per camera</h2>
{_calibration_table(calibration_report)}
<h2>Calibration self-checks: {html.escape(calibration_report.get("checks", {}).get("verdict", "not run"))}</h2>
{_checks_table(calibration_report)}
<h2>Scores against ground truth</h2>
{_metrics_table(metrics)}
<h2>Stage timings (s)</h2>
{_table(timing_rows, ["stage", "seconds"])}
<script>{js}</script>
</body></html>
"""


def write_report(path: str | Path, *args, **kwargs) -> Path:
    """:func:`build_report` written atomically to ``path``."""
    return write_text(path, build_report(*args, **kwargs))
