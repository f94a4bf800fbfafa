"""Where running buses, memories and logs live: one private run directory per user."""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "HIL_RUN_DIR"


def run_dir(create: bool = True) -> Path:
    """The run directory: $HIL_RUN_DIR, else $XDG_RUNTIME_DIR/hil, else /tmp/hil-$UID.

    Created with owner-only permissions (0700) so sockets and memory files in it are private.
    """
    if override := os.environ.get(ENV_VAR):
        path = Path(override)
    elif xdg := os.environ.get("XDG_RUNTIME_DIR"):
        path = Path(xdg) / "hil"
    else:
        path = Path(f"/tmp/hil-{os.getuid()}")
    if create:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        os.chmod(path, 0o700)
    return path
