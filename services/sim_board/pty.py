"""The simulated board's serial port: a pty whose slave path is published as a symlink (both board layers)."""

from __future__ import annotations

import os
import tty
from pathlib import Path


def publish_link(link: Path, target: str) -> None:
    """Point `link` at `target` atomically: a reader sees the old link or the new one, never none."""
    link.parent.mkdir(parents=True, exist_ok=True)
    tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    try:
        tmp.unlink()
    except FileNotFoundError:
        pass
    os.symlink(target, tmp)
    os.replace(tmp, link)


class Pty:
    """A raw pseudo-terminal whose slave path is published as a symlink."""

    def __init__(self, link: Path):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.link = link
        publish_link(link, self.path)

    def close(self) -> None:
        try:
            if os.readlink(self.link) == self.path:
                self.link.unlink()
        except OSError:
            pass
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
