"""What the package ships beside its code, found by name: the example configs (`configs/`,
installed as `pabal.configs`) and the trained merge policies (`policies/`, as
`pabal.policies`). A path that exists always wins, so a user's own file is never shadowed."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from pabal.inputs import InputError

CONFIGS, POLICIES = "pabal.configs", "pabal.policies"


def _folder(package: str) -> Path:
    return Path(str(files(package)))


def config_names() -> list[str]:
    """The bundled configs, by the name `pabal-launch NAME` takes (the file name less .yaml)."""
    return sorted(p.stem for p in _folder(CONFIGS).glob("*.yaml"))


def policy_names() -> list[str]:
    return sorted(p.stem for p in _folder(POLICIES).glob("*.pt"))


def find_config(arg: str | Path) -> Path:
    """`arg` if it is a file (or anything else that exists: reading it then says what is
    wrong), else the bundled config it names: `cluster`, `cluster.yaml` or
    `configs/cluster.yaml`."""
    return _find(Path(arg), CONFIGS, ".yaml", config_names, "config")


def find_policy(arg: str | Path) -> Path:
    """`arg` if it exists, else the bundled policy it names: `dsac-safe`, `dsac-safe.pt` or
    `policies/dsac-safe.pt`."""
    return _find(Path(arg), POLICIES, ".pt", policy_names, "policy file")


def _find(path: Path, package: str, suffix: str, names, what: str) -> Path:
    if path.exists():
        return path
    name = path.name if path.suffix == suffix else path.name + suffix
    bundled = _folder(package) / name
    if path.parent in (Path("."), Path(package.rpartition(".")[2])) and bundled.is_file():
        return bundled
    raise InputError(f"{path}: {what} not found (bundled: {', '.join(names())})")
