"""Where a recording goes: a file, a spawned viewer, the web viewer, or a running viewer."""

from __future__ import annotations

import os
import shutil
import sys
import urllib.parse
import uuid
from pathlib import Path

import rerun as rr

from scenarios.rrlog import blueprint, log_results
from scenarios.runner import CaseResult

APP_ID = "telerecon"
WEB_PORT = 9090


def viewer_command() -> str:
    """How the user starts the viewer: ``rerun`` if it is on PATH, else the venv's copy."""
    if shutil.which("rerun"):
        return "rerun"
    viewer = Path(sys.executable).with_name("rerun")
    try:
        return str(viewer.relative_to(Path.cwd()))
    except ValueError:
        return str(viewer)


def write_recording(name: str, results: list[CaseResult], *, save: str | None = None,
                    spawn: bool = False, serve: bool = False,
                    connect: str | None = None) -> str | None:
    """Log ``results`` to the chosen sink; return a line telling the user where it went.

    A saved file is written under a temporary name and renamed only once it is
    complete, so an interrupted run leaves no file that looks finished.
    """
    rec = rr.RecordingStream(APP_ID, recording_id=f"{name}-{uuid.uuid4().hex[:8]}")
    bp = blueprint(results)
    if save:
        path = Path(save)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.partial")
        try:
            rec.save(tmp, default_blueprint=bp)
            log_results(rec, results)
            rec.flush()
            rec.disconnect()
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        return f"recording saved to {path}; open it with: {viewer_command()} {path}"
    if spawn:
        # The venv's viewer, so spawn works without the venv on PATH.
        viewer = Path(sys.executable).with_name("rerun")
        rec.spawn(default_blueprint=bp, executable_path=str(viewer) if viewer.exists()
                  else None)
        log_results(rec, results)
        rec.flush()
        return "recording sent to the spawned Rerun viewer"
    if connect:
        rec.connect_grpc(connect, default_blueprint=bp)
        log_results(rec, results)
        rec.flush()
        return f"recording sent to {connect}"
    if serve:
        uri = rec.serve_grpc(default_blueprint=bp)
        log_results(rec, results)
        rr.serve_web_viewer(web_port=WEB_PORT, connect_to=uri, open_browser=False)
        url = f"http://localhost:{WEB_PORT}/?url={urllib.parse.quote(uri, safe=':/')}"
        return f"serving the web viewer at {url} (Ctrl-C to stop)"
    return None
