"""Where a recording goes: a file, a spawned viewer, the web viewer, or a running viewer.

A :class:`Sink` is opened before the run, so live sinks show the data as it is
produced, and closed after it.  Everything a sink needs from the outside (a
writable file name, a viewer that answers, free ports) is checked in
:meth:`Sink.open`, before any work: bad input is a :class:`ConfigError`.

* A saved file is written under a temporary name and renamed only once it is
  complete: an interrupted or failed run leaves no file that looks finished,
  and no directory it had to create.
* ``serve`` runs Rerun's own server (``rerun --serve-web --bind ADDR``) as a
  child process.  The SDK's in-process server cannot do the job: it lives
  only as long as its ``RecordingStream`` (it closed about 4 s after the run,
  while the URL was still printed) and both it and the SDK's web-viewer
  server bind every interface, with no option to change that.  The child
  holds the data for late viewers until :meth:`Sink.stop` (Ctrl-C of
  ``telerecon run --serve``), and dies with this process even on SIGKILL
  (Linux: ``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

from telerecon.config import ConfigError, cut
from telerecon.files import AtomicFile
from telerecon.supervisor import dies_with_this_process

if TYPE_CHECKING:  # pragma: no cover - Rerun loads in Sink.open: checks and headless runs skip it
    import rerun as rr
    import rerun.blueprint as rrb

APP_ID = "telerecon"
WEB_PORT = 9090
GRPC_PORT = 9876
#: the default address ``serve`` listens on: this machine only
BIND = "127.0.0.1"
#: how long ``connect`` waits for a viewer to answer, before the run and after it (s)
CONNECT_TIMEOUT_S = 2.0
FLUSH_TIMEOUT_S = 10.0
#: how long the served viewer may take to listen (s)
SERVE_START_TIMEOUT_S = 15.0
#: what the server keeps for viewers that connect late; beyond it Rerun drops the oldest data
SERVER_MEMORY_LIMIT = "2GiB"


def check_port(port: int, flag: str) -> None:
    """ConfigError unless ``port`` is a TCP port number (1 to 65535)."""
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ConfigError(f"{flag} must be a port number from 1 to 65535, got {port!r}")


def check_port_free(port: int, host: str = BIND) -> None:
    """OSError if ``port`` cannot be bound on ``host`` (checked before any work starts)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                       socket.SOCK_STREAM) as s:
        s.bind((host, port))


def check_save_path(save: str) -> None:
    """ConfigError unless ``save`` names a ``.rrd`` file this process could write.

    Every path component must fit the file system's name limit, counting the
    temporary name the file is written under; the directory must exist or be
    creatable.  Nothing is left behind by the check.
    """
    if not save.endswith(".rrd"):
        raise ConfigError(f"--save expects a .rrd file name, got {cut(save)!r}")
    try:
        _check_save_path(save)
    except OSError as e:  # a stat that the file system refuses (a folder we may not read)
        raise ConfigError(f"--save: cannot write {cut(save)!r}: {e.strerror}") from None


def _check_save_path(save: str) -> None:
    path = Path(save)
    tmp_name = AtomicFile(path).tmp.name
    limit = _name_max(path.parent)
    for part in path.parent.parts:
        if len(os.fsencode(part)) > limit:
            raise ConfigError(f"--save: a folder name in {cut(save)!r} is too long "
                              f"({len(os.fsencode(part))} bytes; this file system allows {limit})")
    if len(os.fsencode(tmp_name)) > limit:
        raise ConfigError(f"--save: the file name in {cut(save)!r} is too long "
                          f"({len(os.fsencode(path.name))} bytes, {len(os.fsencode(tmp_name))} "
                          f"with the temporary name it is written under; this file system "
                          f"allows {limit})")
    if path.is_dir():
        raise ConfigError(f"--save: {cut(save)!r} is a directory")
    created = make_parents(path, save)
    try:
        fd = os.open(path.with_name(tmp_name), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:  # a stale temporary file of a killed run: writable if removable
        fd = None
    except OSError as e:
        remove_dirs(created)
        raise ConfigError(f"--save: cannot write {cut(save)!r}: {e.strerror}") from None
    if fd is not None:
        os.close(fd)
        os.unlink(path.with_name(tmp_name))
    remove_dirs(created)


def _name_max(directory: Path) -> int:
    d = directory
    while not d.exists() and d != d.parent:
        d = d.parent
    try:
        return os.pathconf(d if d.is_dir() else d.parent, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def make_parents(path: Path, save: str) -> list[Path]:
    """Create ``path``'s missing directories; return them, deepest first."""
    missing = []
    d = path.parent
    while not d.exists() and d != d.parent:
        missing.append(d)
        d = d.parent
    if d.exists() and not d.is_dir():
        raise ConfigError(f"--save: {str(d)!r} is not a directory")
    created: list[Path] = []
    for m in reversed(missing):
        try:
            m.mkdir()
        except OSError as e:
            remove_dirs(created)
            raise ConfigError(f"--save: cannot create {cut(str(m))!r}: {e.strerror}") from None
        created.insert(0, m)
    return created


def remove_dirs(dirs: list[Path]) -> None:
    for d in dirs:  # deepest first; only if still empty
        with contextlib.suppress(OSError):
            d.rmdir()


def check_connect_url(url: str) -> tuple[str, int]:
    """``(host, port)`` of a viewer URL ``rerun+http://HOST:PORT/proxy``, or ConfigError."""
    u = urllib.parse.urlsplit(url)
    try:
        port = u.port
    except ValueError:
        port = -1
    if (u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname
            or u.path != "/proxy" or port == -1):
        raise ConfigError(f"--connect expects a viewer URL like rerun+http://127.0.0.1:9876/proxy"
                          f", got {cut(url)!r}")
    return u.hostname, port if port is not None else (80 if u.scheme == "rerun+http" else 443)


def _reachable(host: str, port: int, timeout: float) -> OSError | None:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return None
    except OSError as e:
        return e


#: the HTTP/2 connection preface and an empty SETTINGS frame
_H2_HELLO = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def probe_viewer(url: str, timeout: float | None = None) -> str | None:
    """Why no Rerun viewer takes data at ``url``, or None if one could.

    A TCP connect, then (plain ``rerun+http``) the HTTP/2 greeting gRPC
    starts with: a Rerun viewer or server answers with its SETTINGS frame.
    Without this, Rerun's client retries in the background for as long as
    the run lasts and then hangs on anything that accepts but does not speak
    gRPC.  ``timeout``: for the connect and for the answer (default
    CONNECT_TIMEOUT_S, read at the call).
    """
    timeout = CONNECT_TIMEOUT_S if timeout is None else timeout
    host, port = check_connect_url(url)
    try:
        s = socket.create_connection((host, port), timeout=timeout)
    except OSError as e:
        return e.strerror or str(e) or type(e).__name__
    with s:
        if urllib.parse.urlsplit(url).scheme != "rerun+http":
            return None  # TLS: the TCP connect is what can be checked cheaply
        head = b""
        try:
            s.sendall(_H2_HELLO)
            while len(head) < 9:
                more = s.recv(9 - len(head))
                if not more:
                    break
                head += more
        except OSError:
            pass
    if len(head) < 9 or head[3] != 0x04:
        return "something listens there, but it does not answer as a Rerun viewer"
    return None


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


def rerun_binary() -> str:
    """The Rerun CLI binary itself (not the Python wrapper, which would outlive a signal)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).with_name("rerun.exe" if os.name == "nt" else "rerun")
        if exe.is_file():
            return str(exe)
    except ImportError:  # pragma: no cover - rerun-sdk always brings rerun_cli
        pass
    return shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


_SERVING: list[Sink] = []


@atexit.register
def _stop_all() -> None:
    for s in list(_SERVING):
        s.stop()


def serving() -> list[Sink]:
    """The sinks of this process whose web viewer is up."""
    return [s for s in _SERVING if s.serving]


def wait_for_stop(is_up) -> int | None:
    """Block until SIGINT or SIGTERM (return its number) or until ``is_up()`` is false (None).

    The handlers are this function's only while it waits, so the signal ends
    the wait, not the process, and the caller stops the server in order.
    """
    import threading

    if threading.current_thread() is not threading.main_thread():  # pragma: no cover
        while is_up():
            time.sleep(0.2)
        return None
    got: list[int] = []

    def stop(signum, frame):
        got.append(signum)

    old = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not got and is_up():
            time.sleep(0.2)  # the handler runs within this; PEP 475 resumes the sleep
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return got[0] if got else None


class Sink:
    """One recording and where it goes; exactly one of the options is used."""

    def __init__(self, name: str, *, save: str | None = None, spawn: bool = False,
                 serve: bool = False, connect: str | None = None, web_port: int = WEB_PORT,
                 grpc_port: int = GRPC_PORT, bind: str = BIND) -> None:
        self.name = name
        self.web_port, self.grpc_port, self.bind = web_port, grpc_port, bind
        self.save, self.spawn, self.serve, self.connect = save, spawn, serve, connect
        self.rec: rr.RecordingStream | None = None
        self._file: AtomicFile | None = None
        self._dirs: list[Path] = []
        self._server: subprocess.Popen | None = None
        self._closed = False
        self.url: str | None = None
        #: where other processes send their part of this recording (a live run's sides)
        self.grpc_url: str | None = None
        self.detail = ""  #: said with the saved file's name, e.g. how it was decimated

    def check(self) -> None:
        """Everything that can be checked before the run; ConfigError if it fails."""
        if self.save:
            check_save_path(self.save)
        if self.connect:
            _, port = check_connect_url(self.connect)
            why = probe_viewer(self.connect)
            if why is not None:
                raise ConfigError(f"--connect: no viewer answers at {cut(self.connect)} "
                                  f"({why}); start one with: {viewer_command()} --port {port}")
        if self.serve:
            import ipaddress

            try:
                ipaddress.ip_address(self.bind)
            except ValueError:
                raise ConfigError(f"--bind expects an IP address such as 127.0.0.1, got "
                                  f"{cut(self.bind)!r}") from None
            check_port(self.web_port, "--web-port")
            check_port(self.grpc_port, "--grpc-port")
            if self.web_port == self.grpc_port:
                raise ConfigError("--web-port and --grpc-port must differ")
            for port in (self.web_port, self.grpc_port):
                try:
                    check_port_free(port, self.bind)
                except OSError as e:
                    raise ConfigError(f"--serve: port {port} is not free on {self.bind} "
                                      f"({e.strerror}); choose another with "
                                      "--web-port/--grpc-port") from None

    def open(self, bp: rrb.Blueprint, recording_id: str | None = None) -> rr.RecordingStream:
        """Open the recording (``recording_id``: share one with other processes)."""
        import rerun as rr

        self.check()
        rec = rr.RecordingStream(APP_ID, recording_id=recording_id
                                 or f"{self.name}-{uuid.uuid4().hex[:8]}")
        self.rec = rec
        try:
            if self.save:
                path = Path(self.save)
                self._dirs = make_parents(path, self.save)
                self._file = AtomicFile(path)
                rec.save(self._file.tmp, default_blueprint=bp)
            elif self.spawn:
                # The venv's viewer, so spawn works without the venv on PATH.
                viewer = Path(sys.executable).with_name("rerun")
                rec.spawn(default_blueprint=bp,
                          executable_path=str(viewer) if viewer.exists() else None)
                self.grpc_url = f"rerun+http://127.0.0.1:{GRPC_PORT}/proxy"
            elif self.connect:
                rec.connect_grpc(self.connect, default_blueprint=bp)
                self.grpc_url = self.connect
            elif self.serve:
                grpc_url = self._start_server()
                rec.connect_grpc(grpc_url, default_blueprint=bp)
                self.grpc_url = grpc_url
        except BaseException:  # Ctrl-C or SIGTERM while opening: leave nothing behind
            self.close(False)
            raise
        return rec

    # ------------------------------------------------------------------ serve

    def _host(self) -> str:
        """Where this machine reaches the server (a wildcard bind is reached on loopback)."""
        return {"0.0.0.0": "127.0.0.1", "::": "[::1]"}.get(  # noqa: S104
            self.bind, f"[{self.bind}]" if ":" in self.bind else self.bind)

    def _start_server(self) -> str:
        host = self._host()
        grpc_url = f"rerun+http://{host}:{self.grpc_port}/proxy"
        self.url = f"http://{host}:{self.web_port}/?url={urllib.parse.quote(grpc_url, safe='')}"
        log = tempfile.TemporaryFile()
        self._server = subprocess.Popen(
            [rerun_binary(), "--serve-web", "--bind", self.bind, "--port", str(self.grpc_port),
             "--web-viewer-port", str(self.web_port), "--server-memory-limit",
             SERVER_MEMORY_LIMIT],
            stdin=subprocess.DEVNULL, stdout=log, stderr=log,
            # its own session: Ctrl-C reaches telerecon, which stops the server in order
            start_new_session=True, preexec_fn=dies_with_this_process(signal.SIGTERM))
        _SERVING.append(self)
        deadline = time.monotonic() + SERVE_START_TIMEOUT_S
        bare = host.strip("[]")
        while any(_reachable(bare, p, 0.2) for p in (self.grpc_port, self.web_port)):
            if self._server.poll() is not None or time.monotonic() > deadline:
                log.seek(0)
                lines = log.read().decode(errors="replace").strip().splitlines()
                self.stop()
                raise ConfigError(f"--serve: the Rerun server did not start "
                                  f"({lines[-1][-200:] if lines else 'no output'})")
            time.sleep(0.05)
        log.close()  # the child keeps its own descriptor
        return grpc_url

    @property
    def serving(self) -> bool:
        """Whether the served viewer is up."""
        return self._server is not None and self._server.poll() is None

    def stop(self) -> None:
        """Stop serving (the web viewer and its data go away); no-op otherwise."""
        srv, self._server = self._server, None
        if self in _SERVING:
            _SERVING.remove(self)
        if srv is None:
            return
        if self.rec is not None:
            self.rec.disconnect()
        if srv.poll() is None:
            srv.terminate()
            try:
                srv.wait(5)
            except subprocess.TimeoutExpired:
                srv.kill()
                srv.wait()

    # ------------------------------------------------------------------ close

    def close(self, ok: bool) -> str | None:
        """Finish the recording; return a line telling the user where it went.

        With ``serve`` the server keeps running, holding the data, until
        :meth:`stop`.  A live sink whose viewer did not take the data is an
        error (ConfigError) on a run that went well.
        """
        rec = self.rec
        if rec is None or self._closed:
            return None
        self._closed = True
        if self.serve:
            if not ok:
                self.stop()
                return None
            self._flush(rec, "the served viewer")
            return f"serving the web viewer at {self.url} (Ctrl-C to stop)"
        if self.connect and ok:
            self._flush(rec, f"the viewer at {self.connect}")
        rec.disconnect()  # flushes, and writes the file's footer
        if self.save:
            if self._file is None:  # interrupted before the file was made
                remove_dirs(self._dirs)
                return None
            if not ok:
                self._file.abort()
                remove_dirs(self._dirs)
                return None
            try:
                self._file.commit()
            except OSError as e:
                self._file.abort()
                remove_dirs(self._dirs)
                raise ConfigError(f"--save: could not write {cut(self.save)!r}: "
                                  f"{e.strerror}") from None
            detail = f" ({self.detail})" if self.detail else ""
            return (f"recording saved to {self.save}{detail}; open it with: "
                    f"{viewer_command()} {self.save}")
        return "recording sent to the viewer" if ok else None

    def _flush(self, rec: rr.RecordingStream, who: str) -> None:
        try:
            rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except Exception as e:  # noqa: BLE001 - Rerun raises a bare Exception type here
            self.stop()
            rec.disconnect()
            raise ConfigError(f"{who} did not take the recording ({str(e)[:200]})") from None
