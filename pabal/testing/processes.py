"""Stopping the launchers that tests and harnesses start."""

from __future__ import annotations

import signal
import subprocess


def stop_launcher(launcher: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """SIGINT (the launcher then stops its processes, the owner last), SIGKILL if it hangs."""
    if launcher.poll() is not None:
        return
    launcher.send_signal(signal.SIGINT)
    try:
        launcher.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        launcher.kill()
        launcher.communicate()
