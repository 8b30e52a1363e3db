"""`import pabal` and `import pabal.shield` stay light: no torch, libsumo or zenoh."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("torch", "libsumo", "traci", "zenoh")


@pytest.mark.parametrize("module", ["pabal", "pabal.shield", "pabal.config"])
def test_light_imports(module):
    code = f"import sys, {module}; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_the_monitor_does_not_import_torch():
    """pabal-monitor starts in a fraction of a second, also on a loaded node."""
    code = "import sys, pabal.cli.monitor, pabal.monitor.live; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_subpackages_map_to_their_folders():
    import pabal.env
    import pabal.shield

    assert pabal.env.__file__.replace("\\", "/").endswith("/env/__init__.py")
    assert pabal.shield.__file__.replace("\\", "/").endswith("/shield/__init__.py")
