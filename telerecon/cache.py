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
from telerecon.remote.pipeline import RemoteChunk, remote_inputs

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config


def remote_key(cfg: Config) -> str:
    """Everything the remote trajectory of ``cfg`` depends on, as one string.

    Made of :func:`telerecon.remote.pipeline.remote_inputs`: the config tables
    the remote side declares it reads (:data:`~telerecon.remote.pipeline.READS`,
    every field of each, ``channel.forward`` among them), the content of the
    files it reads (an edited robot or reference file is a different key), and
    a digest of its code and of MuJoCo's, numpy's and numba's versions (a disk
    cache written by other code is not replayed).  Nothing else: cases that
    differ only in the measurements' link, the local side, the metrics or the
    logging share one plant run.
    """
    return json.dumps(remote_inputs(cfg), sort_keys=True)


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

    The remote trajectory depends only on what :func:`remote_key` holds, so
    any later run with the same key replays it instead of simulating again.  Files are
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
                if str(f["key"]) == key:  # q_m, qd_m are there only when sensed
                    traj = RemoteChunk(**{fl.name: f[fl.name]
                                          for fl in dataclasses.fields(RemoteChunk)
                                          if fl.name in f.files})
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
                np.savez(tmp, key=np.array(key), **traj.arrays())
