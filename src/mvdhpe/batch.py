"""``mvdhpe batch``: ``mvdhpe run`` on many recordings, one results folder each, and one page listing them.

Each session goes into ``OUT/<session folder name>`` (``-2``, ``-3``, ... when two share a name)
and is resumable like any run. A session that fails (bad input, a rejected calibration) is
listed with its error and the others go on. After each session ``batch.json`` and
``index.html`` (every session with its status, frames, persons, self-check verdict, scores
when it has ground truth, time and a link to its report) are rewritten.
"""

from __future__ import annotations

import html
import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path

from .errors import MvdhpeError
from .io.atomic import dumps_json, write_text
from .parallel import Engine, using_engine

log = logging.getLogger(__name__)


def output_names(sessions: Sequence[str | Path]) -> list[str]:
    """A distinct folder name per session: its own name, with ``-2``, ``-3``, ... for repeats."""
    names: list[str] = []
    for s in sessions:
        base = Path(s).resolve().name or "session"
        name, n = base, 1
        while name in names:
            n += 1
            name = f"{base}-{n}"
        names.append(name)
    return names


def run_batch(
    sessions: Sequence[str | Path], out_dir: str | Path, config=None, workers: int | None = None,
    engine: Engine | None = None, accept_doubtful: bool | None = None,
) -> list[dict]:  # fmt: skip
    """:func:`mvdhpe.pipeline.run` on every session on one engine (Ray joined or started once);
    returns one row per session (see :func:`_row`)."""
    from .pipeline import run

    out = Path(out_dir)
    rows: list[dict] = []
    with using_engine(engine or Engine()):
        for session, name in zip(sessions, output_names(sessions), strict=True):
            t0 = time.perf_counter()
            try:
                res = run(session, out / name, config=config, workers=workers, accept_doubtful=accept_doubtful)
                row = _row(session, name, out / name, "ok", "", 0)
                row["metrics"] = {k: res.metrics.get(k) for k in _SCORES if k in res.metrics}
            except MvdhpeError as exc:
                log.warning("%s: %s", session, exc)
                row = _row(session, name, out / name, "failed", str(exc), exc.exit_status)
            row["seconds"] = time.perf_counter() - t0
            rows.append(row)
            write_text(out / "batch.json", dumps_json(rows))
            write_text(out / "index.html", batch_page(rows))
    return rows


_SCORES = ("pcp.average", "mpjpe_mm", "camera.rotation_deg_mean", "camera.position_mm_mean")


def _row(session, name: str, folder: Path, status: str, error: str, exit_status: int) -> dict:
    """What the page lists of one session: status, error, and what its results folder holds."""
    row = {"session": str(session), "name": name, "status": status, "error": error, "exit_status": exit_status,
           "frames": None, "persons": None, "verdict": None, "report": None, "metrics": {}}  # fmt: skip
    report = folder / "calibration_report.json"
    if report.is_file():
        row["verdict"] = json.loads(report.read_text()).get("checks", {}).get("verdict")
    if (folder / "poses3d.npz").is_file() and status == "ok":
        from .poses import load_poses

        poses = load_poses(folder / "poses3d.npz")
        row["frames"], row["persons"] = int(poses.num_frames), int(len(poses.person_ids()))
    if (folder / "report.html").is_file() and status == "ok":
        row["report"] = f"{name}/report.html"
    return row


def batch_page(rows: list[dict]) -> str:
    """One self-contained HTML page listing the sessions of a batch."""
    head = ["session", "status", "frame-sets", "persons", "self-checks", "PCP %", "MPJPE mm", "rotation deg",
            "position mm", "seconds", "report"]  # fmt: skip

    def num(v, digits: int) -> str:
        return "" if v is None else f"{v:.{digits}f}"

    body = []
    for r in rows:
        m = r["metrics"]
        link = f'<a href="{html.escape(r["report"])}">report</a>' if r["report"] else html.escape(r["error"])
        cells = [html.escape(r["name"]), r["status"], r["frames"] or "", r["persons"] or "", r["verdict"] or "",
                 num(m.get("pcp.average"), 1), num(m.get("mpjpe_mm"), 1), num(m.get("camera.rotation_deg_mean"), 2),
                 num(m.get("camera.position_mm_mean"), 0), num(r["seconds"], 1), link]  # fmt: skip
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    ok = sum(r["status"] == "ok" for r in rows)
    table = "<table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>" + "".join(body) + "</table>"
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>mvdhpe batch</title><style>{_STYLE}</style>"
        f"</head><body><h1>mvdhpe batch</h1><p>{ok} of {len(rows)} sessions done.</p>{table}</body></html>\n"
    )


_STYLE = "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc}"
