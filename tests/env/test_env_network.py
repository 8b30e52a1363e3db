"""The SUMO network built by netconvert: cached, concurrency-safe, matching the env geometry."""

import math
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import pytest

from pabal.env.network import RoadGeometry, build_network, geometry_key

pytestmark = pytest.mark.sumo
G = RoadGeometry()


def lanes(net_path):
    root = ET.parse(net_path).getroot()
    return {
        lane.get("id"): [tuple(map(float, p.split(","))) for p in lane.get("shape").split()]
        for lane in root.iter("lane")
        if not lane.get("id").startswith(":")
    }


def test_build_is_cached(tmp_path):
    first = build_network(G, tmp_path)
    stamp = first.net.stat().st_mtime_ns
    again = build_network(G, tmp_path)
    assert again.net == first.net and again.net.stat().st_mtime_ns == stamp
    other = build_network(replace(G, accel_length=120.0), tmp_path)
    assert other.directory != first.directory
    assert geometry_key(G) != geometry_key(replace(G, accel_length=120.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [first.directory.name, other.directory.name]
    )


def test_concurrent_builds_agree(tmp_path):
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda _: build_network(G, tmp_path), range(4)))
    assert len({r.net for r in results}) == 1
    assert results[0].net.stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == [results[0].directory.name]


def test_sumo_lanes_match_the_geometry(tmp_path):
    shapes = lanes(build_network(G, tmp_path).net)
    for edge in ("main_in", "merge", "main_out"):
        offset = 1 if edge == "merge" else 0
        for k in range(G.main_lanes):
            ys = {round(y, 2) for _, y in shapes[f"{edge}_{k + offset}"]}
            assert ys == {round(G.lane_center_y(k + 1), 2)}
    accel = shapes["merge_0"]
    assert {round(y, 2) for _, y in accel} == {round(G.accel_center_y, 2)}
    assert accel[0][0] == pytest.approx(G.merge_x, abs=3.0)
    assert accel[-1][0] == pytest.approx(G.accel_end_x, abs=5.0)
    (x0, y0), (x1, y1) = shapes["ramp_0"][0], shapes["ramp_0"][-1]
    assert math.degrees(math.atan2(y1 - y0, x1 - x0)) == pytest.approx(10.0, abs=0.05)
    assert (x0, y0) == pytest.approx(G.ramp_start, abs=0.01)
    assert shapes["main_out_0"][-1][0] == pytest.approx(G.main_length)
