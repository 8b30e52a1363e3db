"""Road geometry of the on-ramp merge and the SUMO network built from it.

The geometry is analytic (straight mainline along +x, straight ramp at an angle), so the env can
classify positions and measure distances in numpy without asking SUMO. The same numbers are
written as plain node/edge/connection XML and compiled with `netconvert`; the compiled network is
cached under a directory named by a hash of the parameters, so it is rebuilt only when they change.

World frame: SUMO's x/y network frame (m). The mainline's left edge is the line y = 0 and its
lanes lie below it; traffic drives towards +x.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

EGO_VCLASS = "custom1"
NETWORK_FORMAT = 1  # bump when the XML written below changes meaning


@dataclass(frozen=True)
class RoadGeometry:
    """Parameters of the merge; defaults follow the paper's "Implementation details".

    The acceleration lane is 150 m long: at the ramp speeds of 10-20 m/s it gives the ego 7-15 s
    (two to four passing gaps per mainline lane at medium density) to match speed and merge,
    while the 70 m of mainline left downstream keep the leaders of a just-merged ego on the
    network. The paper fixes only the 320 m mainline and the junction at 100 m, which cap it
    at 220 m.
    """

    main_length: float = 320.0
    main_lanes: int = 3
    lane_width: float = 3.75
    speed_limit: float = 35.0
    merge_x: float = 100.0
    ramp_angle_deg: float = 10.0
    ramp_length: float = 50.0
    accel_length: float = 150.0
    ramp_speed_limit: float = 25.0

    @cached_property
    def ramp_angle(self) -> float:
        return math.radians(self.ramp_angle_deg)

    @cached_property
    def accel_end_x(self) -> float:
        return self.merge_x + self.accel_length

    @cached_property
    def main_right_y(self) -> float:
        """y of the mainline's right edge (the boundary between lane 0 and the accel lane)."""
        return -self.main_lanes * self.lane_width

    @cached_property
    def accel_center_y(self) -> float:
        return self.main_right_y - 0.5 * self.lane_width

    @cached_property
    def accel_right_y(self) -> float:
        return self.main_right_y - self.lane_width

    @cached_property
    def ramp_dir(self) -> tuple[float, float]:
        return (math.cos(self.ramp_angle), math.sin(self.ramp_angle))

    @cached_property
    def ramp_end(self) -> tuple[float, float]:
        """Ramp centreline point where it meets the acceleration lane's centre."""
        return (self.merge_x, self.accel_center_y)

    @cached_property
    def ramp_start(self) -> tuple[float, float]:
        c, s = self.ramp_dir
        return (self.merge_x - self.ramp_length * c, self.accel_center_y - self.ramp_length * s)

    def ramp_point(self, along: float, offset: float = 0.0) -> np.ndarray:
        """Point `along` metres along the ramp centreline, `offset` metres to its left."""
        c, s = self.ramp_dir
        x0, y0 = self.ramp_start
        return np.array([x0 + along * c - offset * s, y0 + along * s + offset * c])

    def lane_center_y(self, lane: int) -> float:
        """Cross-section lane index: 0 = acceleration lane, 1..main_lanes = mainline lanes."""
        return self.accel_right_y + (lane + 0.5) * self.lane_width

    @cached_property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) boundary polylines of the region the ego may drive in.

        The region is the ramp, then the acceleration lane and the mainline from the junction on.
        Left: the ramp's left edge, up the junction line x = merge_x to the mainline's left edge,
        then along it. Right: the ramp's right edge, the acceleration lane's right edge, the
        lane's end wall at accel_end_x, then the mainline's right edge. Both are ordered along
        travel, with the drivable side to the right of `left` and to the left of `right`.
        """
        half = 0.5 * self.lane_width
        left = np.array(
            [
                self.ramp_point(0.0, half),
                self.ramp_point(self.ramp_length, half),
                [self.merge_x, 0.0],
                [self.main_length, 0.0],
            ]
        )
        right = np.array(
            [
                self.ramp_point(0.0, -half),
                [self.merge_x, self.accel_right_y],
                [self.accel_end_x, self.accel_right_y],
                [self.accel_end_x, self.main_right_y],
                [self.main_length, self.main_right_y],
            ]
        )
        return left, right


@dataclass(frozen=True)
class NetworkFiles:
    """The compiled network and the cache directory holding it (and its route file)."""

    net: Path
    directory: Path


def _nodes_xml(g: RoadGeometry) -> str:
    r0 = g.ramp_start
    nodes = [
        ("m0", 0.0, 0.0),
        ("m1", g.merge_x, 0.0),
        ("m2", g.accel_end_x, 0.0),
        ("m3", g.main_length, 0.0),
        ("r0", r0[0], r0[1]),
    ]
    rows = [f'  <node id="{n}" x="{x:.4f}" y="{y:.4f}" type="priority"/>' for n, x, y in nodes]
    return "<nodes>\n" + "\n".join(rows) + "\n</nodes>\n"


def _edges_xml(g: RoadGeometry) -> str:
    common = f'speed="{g.speed_limit}" width="{g.lane_width}"'
    r0, r1 = g.ramp_start, g.ramp_end
    n = g.main_lanes
    return (
        "<edges>\n"
        f'  <edge id="main_in" from="m0" to="m1" numLanes="{n}" {common}/>\n'
        f'  <edge id="merge" from="m1" to="m2" numLanes="{n + 1}" {common}>\n'
        f'    <lane index="0" allow="{EGO_VCLASS}"/>\n'
        "  </edge>\n"
        f'  <edge id="main_out" from="m2" to="m3" numLanes="{n}" {common}/>\n'
        f'  <edge id="ramp" from="r0" to="m1" numLanes="1" speed="{g.ramp_speed_limit}" '
        f'width="{g.lane_width}" allow="{EGO_VCLASS}" spreadType="center" '
        f'shape="{r0[0]:.4f},{r0[1]:.4f} {r1[0]:.4f},{r1[1]:.4f}"/>\n'
        "</edges>\n"
    )


def _connections_xml(g: RoadGeometry) -> str:
    rows = ['  <connection from="ramp" to="merge" fromLane="0" toLane="0"/>']
    for lane in range(g.main_lanes):
        rows.append(
            f'  <connection from="main_in" to="merge" fromLane="{lane}" toLane="{lane + 1}"/>'
        )
        rows.append(
            f'  <connection from="merge" to="main_out" fromLane="{lane + 1}" toLane="{lane}"/>'
        )
    return "<connections>\n" + "\n".join(rows) + "\n</connections>\n"


def _routes_xml() -> str:
    """Routes only; vehicle types are added at run time (see `pabal.env.traffic`)."""
    return (
        "<routes>\n"
        '  <route id="main" edges="main_in merge main_out"/>\n'
        '  <route id="ramp" edges="ramp merge main_out"/>\n'
        "</routes>\n"
    )


def sumo_home() -> Path:
    import sumo

    return Path(sumo.SUMO_HOME)


def _sumo_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eclipse-sumo")
    except PackageNotFoundError:
        return "unknown"


def geometry_key(g: RoadGeometry) -> str:
    payload = json.dumps(
        {"geometry": asdict(g), "format": NETWORK_FORMAT, "sumo": _sumo_version()}, sort_keys=True
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def default_cache_dir() -> Path:
    base = os.environ.get("PABAL_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "pabal"
    )
    return Path(base) / "net"


def _compile(g: RoadGeometry, out: Path) -> None:
    (out / "merge.nod.xml").write_text(_nodes_xml(g))
    (out / "merge.edg.xml").write_text(_edges_xml(g))
    (out / "merge.con.xml").write_text(_connections_xml(g))
    (out / "merge.rou.xml").write_text(_routes_xml())
    cmd = [
        str(sumo_home() / "bin" / "netconvert"),
        "--node-files=merge.nod.xml",
        "--edge-files=merge.edg.xml",
        "--connection-files=merge.con.xml",
        "--output-file=merge.net.xml",
        "--offset.disable-normalization=true",
        "--no-turnarounds=true",
        "--junctions.corner-detail=0",
        "--no-warnings=true",
    ]
    env = {**os.environ, "SUMO_HOME": str(sumo_home())}
    result = subprocess.run(cmd, cwd=out, env=env, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"netconvert failed ({result.returncode}): {result.stderr.strip()}")


def build_network(g: RoadGeometry, cache_dir: Path | None = None) -> NetworkFiles:
    """Compile the network for `g` once; later calls with equal parameters reuse the cache.

    Each build happens in a private temporary directory that is renamed into place, so actor
    processes starting together never see a half-written network: the loser of the rename race
    discards its copy and uses the winner's.
    """
    root = cache_dir or default_cache_dir()
    final = root / geometry_key(g)
    net = final / "merge.net.xml"
    if not net.exists():
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=root))
        try:
            _compile(g, tmp)
            os.rename(tmp, final)
        except OSError:
            if not net.exists():
                raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return NetworkFiles(net=net, directory=final)


def cached_text(directory: Path, stem: str, suffix: str, text: str) -> Path:
    """Write `text` once to directory/<stem>-<hash><suffix> (atomically) and return the path."""
    path = directory / f"{stem}-{hashlib.sha256(text.encode()).hexdigest()[:16]}{suffix}"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=directory)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path
