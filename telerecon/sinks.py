"""Where a recording goes: a file, a spawned viewer, the web viewer, or a running viewer.

A :class:`Sink` is opened before the run, so live sinks show the data as it is
produced, and closed after it.  A saved file is written under a temporary name
and renamed only once it is complete: an interrupted or failed run leaves no
file that looks finished.
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
import urllib.parse
import uuid
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from telerecon.files import AtomicFile

APP_ID = "telerecon"
WEB_PORT = 9090
GRPC_PORT = 9876


def check_port_free(port: int) -> None:
    """OSError if ``port`` cannot be bound on this machine (checked before any work starts)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("0.0.0.0", port))


def viewer_command() -> str:
    """How the user starts the viewer: ``rerun`` if it is on PATH, else the venv's copy."""
    if shutil.which("rerun"):
        return "rerun"
    viewer = Path(sys.executable).with_name("rerun")
    try:
        return str(viewer.relative_to(Path.cwd()))
    except ValueError:
        return str(viewer)


def has_display() -> bool:
    """Whether a native viewer window could open here."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or (
        sys.platform in ("darwin", "win32"))


class Sink:
    """One recording and where it goes; exactly one of the options is used."""

    def __init__(self, name: str, *, save: str | None = None, spawn: bool = False,
                 serve: bool = False, connect: str | None = None, web_port: int = WEB_PORT,
                 grpc_port: int = GRPC_PORT) -> None:
        self.name = name
        self.web_port, self.grpc_port = web_port, grpc_port
        self.save, self.spawn, self.serve, self.connect = save, spawn, serve, connect
        self.rec: rr.RecordingStream | None = None
        self._file: AtomicFile | None = None
        self.url: str | None = None

    def open(self, bp: rrb.Blueprint) -> rr.RecordingStream:
        rec = rr.RecordingStream(APP_ID, recording_id=f"{self.name}-{uuid.uuid4().hex[:8]}")
        if self.save:
            path = Path(self.save)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file = AtomicFile(path)
            rec.save(self._file.tmp, default_blueprint=bp)
        elif self.spawn:
            # The venv's viewer, so spawn works without the venv on PATH.
            viewer = Path(sys.executable).with_name("rerun")
            rec.spawn(default_blueprint=bp,
                      executable_path=str(viewer) if viewer.exists() else None)
        elif self.connect:
            rec.connect_grpc(self.connect, default_blueprint=bp)
        elif self.serve:
            uri = rec.serve_grpc(grpc_port=self.grpc_port, default_blueprint=bp)
            rr.serve_web_viewer(web_port=self.web_port, connect_to=uri, open_browser=False)
            self.url = (f"http://localhost:{self.web_port}/"
                        f"?url={urllib.parse.quote(uri, safe=':/')}")
        self.rec = rec
        return rec

    def close(self, ok: bool) -> str | None:
        """Finish the recording; return a line telling the user where it went."""
        rec = self.rec
        if rec is None:
            return None
        if self.serve:
            rec.flush()
            return f"serving the web viewer at {self.url} (Ctrl-C to stop)"
        rec.disconnect()  # flushes, and writes the file's footer
        if self.save:
            assert self._file is not None
            if not ok:
                self._file.abort()
                return None
            self._file.commit()
            return f"recording saved to {self.save}; open it with: {viewer_command()} {self.save}"
        return "recording sent to the viewer" if ok else None
