"""hil.monitor: a live view of a running system (``hil monitor``).

    model   what is shown, read without disturbing the system: a Snapshot per refresh (hil.monitor.model)
    frames  the bus reader thread: frames/s and the last frame per identifier, decoded (hil.monitor.frames)
    app     the textual screen over the snapshots (hil.monitor.app)

``hil monitor --json`` prints the same snapshots as JSON lines, for plotting tools.
"""
