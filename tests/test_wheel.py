"""The wheel is the product: built with `python -m build`, installed into a fresh venv and used
from an empty directory, every entry point works with what the wheel ships (the bundled configs
and policies by name, every subpackage).

Slow: building, installing the dependencies (from pip's cache where it has them) and one small
run of each command take a few minutes.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.slow, pytest.mark.sumo, pytest.mark.zenoh]


def run(argv: list[str], cwd: Path, env: dict[str, str], timeout: float = 300) -> str:
    done = subprocess.run(
        argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )
    assert done.returncode == 0, f"{' '.join(argv)} exited {done.returncode}:\n{done.stderr}"
    return done.stdout + done.stderr


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """A fresh venv holding only the wheel and its dependencies; its bin/ first on PATH."""
    root = tmp_path_factory.mktemp("wheel")
    dist = root / "dist"
    run([sys.executable, "-m", "build", "--outdir", str(dist), str(REPO)], root, dict(os.environ))
    assert {p.suffix for p in dist.iterdir()} == {".whl", ".gz"}  # a wheel and an sdist
    venv = root / "venv"
    run([sys.executable, "-m", "venv", str(venv)], root, dict(os.environ))
    wheel = next(dist.glob("*.whl"))
    run([str(venv / "bin" / "pip"), "install", "--quiet", str(wheel)], root, dict(os.environ), 900)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env['PATH']}"
    empty = root / "empty"
    empty.mkdir()
    return empty, env


@pytest.mark.timeout(1500)
def test_the_installed_wheel_runs_every_entry_point_from_an_empty_directory(installed) -> None:
    cwd, env = installed
    where = run(["python", "-c", "import pabal; print(pabal.__file__)"], cwd, env)
    assert str(REPO) not in where  # the venv's own copy, not the checkout
    out = run(["pabal", "eval", "--methods", "sdsac-0.5,gap-acceptance", "--trials", "3",
               "--workers", "1", "--out", "ev"], cwd, env)  # fmt: skip
    assert (cwd / "ev" / "table.md").exists(), out
    run(["pabal", "demo", "--density", "sparse", "--out", "dm"], cwd, env)
    assert (cwd / "dm" / "demo-sparse.json").exists()
    run(["pabal", "replay", "ev", "--method", "gap-acceptance", "--trial", "0", "--out", "rp"],
        cwd, env)  # fmt: skip
    port = 17000 + os.getpid() % 1000
    out = run(["pabal-launch", "cluster", "--set", "budget.updates=200",
               "--set", "buffer.min_fill=400", "--set", "buffer.warmup_steps=400",
               "--set", "run.name=c", "--set", f"cluster.listen=['tcp/127.0.0.1:{port}']"],
              cwd, env, timeout=600)  # fmt: skip
    assert "final eval score" in out, out
    assert "final eval score" in run(["pabal-monitor", "runs/c"], cwd, env)
    run(["pabal", "curves", "runs/c", "--out", "curves.png"], cwd, env)
    assert (cwd / "curves.png").exists()
    run(["python", "-m", "pabal.testing.soak", "--help"], cwd, env)


def test_an_unknown_config_name_lists_the_bundled_ones(installed) -> None:
    cwd, env = installed
    done = subprocess.run(["pabal-launch", "no-such-config"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert done.returncode == 2
    assert "bundled: " in done.stderr and "cluster" in done.stderr, done.stderr
