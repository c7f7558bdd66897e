"""A small disk for the logger (a scenario's `[disk]` table), and the `fill` fault that takes all the
room left on it mid-run.

The disk is a tmpfs the runner mounts on a fresh folder for the run's MCAP file: it needs no device
or image file, its size is exact, and like a local disk it says ENOSPC at the very write that finds
no room. Mounting needs root (CAP_SYS_ADMIN). The file is copied off the disk before it goes, so
that the verdict reads it where the run was told to write it.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from dream.config import FleetConfig


class DiskUnavailable(RuntimeError):
    """A tmpfs cannot be mounted here."""


class SmallDisk:
    """`size` of tmpfs (mount's `size=`, such as "4m"). A context manager: unmounted and removed even
    when the run fails."""

    def __init__(self, size: str) -> None:
        self.size = size
        self.path = Path(tempfile.mkdtemp(prefix="dream-disk-"))
        self._cfg: FleetConfig | None = None
        self._keep: Path | None = None

    def __enter__(self) -> SmallDisk:
        proc = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={self.size}", "tmpfs", str(self.path)], capture_output=True, text=True
        )
        if proc.returncode != 0:
            self.path.rmdir()
            raise DiskUnavailable(
                f"cannot mount a {self.size} tmpfs on {self.path} (it needs root): {proc.stderr.strip()}"
            )
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            if self._cfg is not None and self._keep is not None:  # set together, by `configure`
                on_disk, self._cfg.logger.out = self._cfg.out, self._keep
                if on_disk.exists():
                    self._keep.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(on_disk, self._keep)
        finally:  # lazily: a process that still holds a file there must not keep the disk mounted
            subprocess.run(["umount", "--lazy", str(self.path)], check=True, capture_output=True)
            self.path.rmdir()

    def configure(self, cfg: FleetConfig) -> None:
        """The run's MCAP file is written on this disk, and copied back to `cfg.out` when it goes."""
        self._cfg, self._keep = cfg, cfg.out
        cfg.logger.out = self.path / cfg.out.name

    def free_bytes(self) -> int:
        st = os.statvfs(self.path)
        return st.f_bavail * st.f_frsize

    def fill(self) -> dict:
        """Take all the room left, each time in one allocation (no gap between two writes in which
        the logger could take the last bytes and find room again later), until none is left."""
        taken = 0
        with (self.path / "filler").open("wb") as f:
            while (free := self.free_bytes()) > 0:
                try:
                    os.posix_fallocate(f.fileno(), taken, free)
                    taken += free
                except OSError as err:  # the logger took some of it meanwhile: take what is left now
                    if err.errno != errno.ENOSPC:
                        raise
        st = os.statvfs(self.path)
        return {"filled_bytes": taken, "disk_bytes": st.f_blocks * st.f_frsize}
