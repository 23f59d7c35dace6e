"""Finished remote trajectories, kept and replayed: one plant run per remote config."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from telerecon.files import atomic_path
from telerecon.remote.pipeline import RemoteChunk
from telerecon.robot import resolve_mjcf

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config


#: bump when the remote side's numerics change, so old disk caches are not reused
REMOTE_FORMAT = 1


def remote_key(cfg: Config) -> str:
    """Everything the remote trajectory depends on (channel and local excluded).

    Includes the MJCF's content, not just its name, so an edited robot file
    is a different key; the same for a ``reference.file``.
    """
    d = cfg.to_dict()
    for k in ("channel", "local", "metrics", "log"):
        d.pop(k)
    d["robot"]["mjcf_sha256"] = hashlib.sha256(resolve_mjcf(cfg.robot.mjcf).read_bytes()
                                               ).hexdigest()
    if cfg.reference.kind == "file":  # an edited reference file is a different key too
        d["reference"]["file_sha256"] = hashlib.sha256(Path(cfg.reference.file).read_bytes()
                                                       ).hexdigest()
    d["format"] = REMOTE_FORMAT
    return json.dumps(d, sort_keys=True)


class RemoteReplay:
    """A recorded remote trajectory served in chunks, in place of a :class:`RemotePipeline`."""

    def __init__(self, cfg: Config, trajectory: RemoteChunk) -> None:
        self.cfg = cfg
        self.trajectory = trajectory
        self.k = 0

    def step(self, n: int) -> RemoteChunk:
        sl = slice(self.k, self.k + n)
        self.k += n
        return self.trajectory.slice(sl)


class RemoteCache:
    """Finished remote trajectories by :func:`remote_key`: in memory, and on disk if asked.

    The remote trajectory depends only on the robot, controller, reference,
    disturbance, SMDO, nominal model, seed, dt and T, so any later run with
    the same remote config replays it instead of simulating again.  Files are
    ``<sha256 of the key>.npz`` under ``directory``; the key is stored inside
    and checked on load, so a collision or a stale file is never used.
    """

    def __init__(self, directory: str | os.PathLike | None = None, keep: int = 4) -> None:
        self.directory = Path(directory) if directory else None
        self.keep = keep
        self._mem: dict[str, RemoteChunk] = {}

    def _path(self, key: str) -> Path:
        assert self.directory is not None
        return self.directory / f"{hashlib.sha256(key.encode()).hexdigest()[:24]}.npz"

    def get(self, key: str) -> tuple[RemoteChunk | None, str]:
        """``(trajectory, "memory" | "disk")`` or ``(None, "simulated")``."""
        if key in self._mem:
            return self._mem[key], "memory"
        if self.directory is not None and self._path(key).is_file():
            with np.load(self._path(key)) as f:
                if str(f["key"]) == key:
                    traj = RemoteChunk(**{fl.name: f[fl.name]
                                          for fl in dataclasses.fields(RemoteChunk)})
                    self._remember(key, traj)
                    return traj, "disk"
        return None, "simulated"

    def _remember(self, key: str, traj: RemoteChunk) -> None:
        self._mem[key] = traj
        while len(self._mem) > self.keep:
            self._mem.pop(next(iter(self._mem)))

    def put(self, key: str, traj: RemoteChunk) -> None:
        self._remember(key, traj)
        if self.directory is not None and not self._path(key).is_file():
            self.directory.mkdir(parents=True, exist_ok=True)
            with atomic_path(self._path(key)) as tmp:
                np.savez(tmp, key=np.array(key), **{f.name: getattr(traj, f.name)
                                                    for f in dataclasses.fields(RemoteChunk)})
