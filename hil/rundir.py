"""Where running buses, memories and logs live: one private run directory per user."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

ENV_VAR = "HIL_RUN_DIR"
SHM = Path("/dev/shm")


def default_run_dir() -> Path:
    """$XDG_RUNTIME_DIR/hil, else /dev/shm/hil-$UID where /dev/shm is there to write in, else /tmp/hil-$UID.

    In memory first: the global memory is a shared file mapping the real-time nodes write every sample, and
    on a disk filesystem the first write to a page the kernel has cleaned waits for the filesystem (ext4's
    page fault handler and its journal). Paced, that stalled every card of the 4-axis system for 5-8 ms now
    and then: 17-58 missed samples a minute with the run directory on this machine's ext4 /tmp, 3 on tmpfs
    (docs/architecture.md, "Latest: the interpreter and the run directory")."""
    if xdg := os.environ.get("XDG_RUNTIME_DIR"):
        return Path(xdg) / "hil"
    if SHM.is_dir() and os.access(SHM, os.W_OK | os.X_OK):
        return SHM / f"hil-{os.getuid()}"
    return Path(f"/tmp/hil-{os.getuid()}")


def run_dir(create: bool = True) -> Path:
    """The run directory: $HIL_RUN_DIR, else :func:`default_run_dir`.

    Created with owner-only permissions (0700) so sockets and memory files in it are private.
    """
    path = Path(override) if (override := os.environ.get(ENV_VAR)) else default_run_dir()
    if create:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        os.chmod(path, 0o700)
    return path


def scratch_run_dir(prefix: str) -> Path:
    """A new private directory inside :func:`run_dir`, for a run that must not meet anyone else's buses
    and memories (a test session, a benchmark, a campaign's run); the caller removes it."""
    return Path(tempfile.mkdtemp(prefix=prefix, dir=run_dir()))
