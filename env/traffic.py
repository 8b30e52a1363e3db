"""Mainline traffic: four driver types and a Poisson source per lane.

SUMO's car-following (Krauss) and lane-change (LC2013, or SL2015 under the sublane model) models
drive the traffic. The types differ in the parameters that decide how a driver treats a merging
vehicle: headway `tau` and `minGap` (gap left ahead), `sigma` (driver imperfection),
`actionStepLength` (reaction time), `lcCooperative` (willingness to change lanes or slow down for
others) and `lcAssertive`/`lcSpeedGain` (how eagerly it takes gaps itself).

Desired speeds: one normal distribution of `speedFactor` over the whole fleet, so desired speed
= speedFactor x the 35 m/s limit, capped by each type's `maxSpeed`.
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pabal.env.network import EGO_VCLASS

FLEET_SPEED_FACTOR = "normc(0.8,0.1,0.5,1.2)"


@dataclass(frozen=True)
class VehicleType:
    """One SUMO vType; `share` is its probability in the fleet mix, `color` is RGB in [0, 1]."""

    name: str
    share: float
    length: float
    width: float
    color: tuple[float, float, float]
    sumo: Mapping[str, str] = field(default_factory=dict)

    def xml(self) -> str:
        attrs = {
            "id": self.name,
            "length": f"{self.length}",
            "width": f"{self.width}",
            "speedFactor": FLEET_SPEED_FACTOR,
            **self.sumo,
        }
        return "  <vType " + " ".join(f'{k}="{v}"' for k, v in attrs.items()) + "/>"


FLEET: tuple[VehicleType, ...] = (
    VehicleType(
        "cooperative",
        0.40,
        4.8,
        1.8,
        (0.20, 0.60, 0.25),
        {
            "vClass": "passenger",
            "accel": "2.6",
            "decel": "4.5",
            "emergencyDecel": "9",
            "sigma": "0.2",
            "tau": "1.6",
            "actionStepLength": "0.5",
            "minGap": "3.0",
            "maxSpeed": "33.3",
            "lcCooperative": "1.0",
            "lcSpeedGain": "0.5",
            "lcAssertive": "0.7",
        },
    ),
    VehicleType(
        "aggressive",
        0.25,
        4.6,
        1.8,
        (0.85, 0.15, 0.15),
        {
            "vClass": "passenger",
            "accel": "3.5",
            "decel": "6.0",
            "emergencyDecel": "9",
            "sigma": "0.3",
            "tau": "0.6",
            "actionStepLength": "0.4",
            "minGap": "1.0",
            "maxSpeed": "41.7",
            "lcCooperative": "0.0",
            "lcSpeedGain": "3.0",
            "lcAssertive": "3.0",
            "lcKeepRight": "0.3",
        },
    ),
    VehicleType(
        "distracted",
        0.20,
        4.8,
        1.8,
        (0.95, 0.65, 0.10),
        {
            "vClass": "passenger",
            "accel": "2.0",
            "decel": "4.0",
            "emergencyDecel": "9",
            "sigma": "0.9",
            "tau": "1.2",
            "minGap": "2.0",
            "actionStepLength": "1.0",
            "maxSpeed": "33.3",
            "lcCooperative": "0.3",
            "lcSpeedGain": "1.0",
            "lcSigma": "0.5",
        },
    ),
    VehicleType(
        "truck",
        0.15,
        12.0,
        2.5,
        (0.20, 0.35, 0.85),
        {
            "vClass": "truck",
            "accel": "1.0",
            "decel": "3.5",
            "emergencyDecel": "7",
            "sigma": "0.3",
            "tau": "1.8",
            "actionStepLength": "0.6",
            "minGap": "3.0",
            "maxSpeed": "25.0",
            "lcCooperative": "0.6",
            "lcSpeedGain": "0.2",
            "lcKeepRight": "2.0",
        },
    ),
)

EGO_TYPE = VehicleType("ego", 0.0, 4.8, 1.8, (0.0, 0.0, 0.0), {"vClass": EGO_VCLASS, "sigma": "0"})

# Arrival rate per mainline lane (vehicles/s), rightmost lane first.
DENSITY_PRESETS: dict[str, tuple[float, ...]] = {
    "sparse": (0.10, 0.10, 0.10),
    "medium": (0.25, 0.25, 0.25),
    "dense": (0.45, 0.45, 0.45),
}


def vtypes_xml(fleet: Sequence[VehicleType]) -> str:
    rows = [t.xml() for t in (*fleet, EGO_TYPE)]
    return "<additional>\n" + "\n".join(rows) + "\n</additional>\n"


def resolve_rates(density: str, lane_rates: Sequence[float] | None, lanes: int) -> np.ndarray:
    """Per-lane arrival rates from a preset name, or the explicit `lane_rates` if given."""
    if lane_rates is None:
        if density not in DENSITY_PRESETS:
            raise ValueError(f"density must be one of {sorted(DENSITY_PRESETS)}, got {density!r}")
        rates = np.array(DENSITY_PRESETS[density], dtype=float)
    else:
        rates = np.asarray(lane_rates, dtype=float)
    if rates.shape != (lanes,) or not np.all(np.isfinite(rates)) or np.any(rates < 0):
        raise ValueError(f"lane_rates must be {lanes} finite rates >= 0 (veh/s), got {rates}")
    return rates


@dataclass(frozen=True)
class StartSpeed:
    """Range of the uniform random start speed of inserted vehicles (m/s)."""

    low: float = 15.0
    high: float = 30.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.low <= self.high:
            raise ValueError(f"start speeds need 0 <= low <= high, got {self.low}, {self.high}")


class TrafficSource:
    """Poisson arrivals on each mainline lane, drawn from the env's RNG so a seed fixes them.

    Vehicle ids are "<type index>.<serial>", so the type (and thus its size) is known from the
    id alone without a SUMO query. Vehicles SUMO cannot insert safely wait at most
    `--max-depart-delay` and are then dropped, which bounds the insertion queue at any rate.
    """

    def __init__(
        self,
        rates: np.ndarray,
        fleet: Sequence[VehicleType],
        start_speed: StartSpeed,
        rng: np.random.Generator,
    ) -> None:
        self.rates = rates
        self.fleet = tuple(fleet)
        self.start_speed = start_speed
        self.rng = rng
        self._cumulative = list(itertools.accumulate(t.share for t in self.fleet))
        self._max_speed = [float(t.sumo.get("maxSpeed", "1e9")) for t in self.fleet]
        self._next = np.full(len(rates), np.inf)
        self._soonest = np.inf
        self._serial = 0

    def restart(self, now: float) -> None:
        self._next = np.array([now + self._gap(r) for r in self.rates])
        self._soonest = float(self._next.min())

    def _gap(self, rate: float) -> float:
        return float(self.rng.exponential(1.0 / rate)) if rate > 0 else np.inf

    def emit(self, sim: Any, now: float) -> None:
        """Add every vehicle whose arrival time has come by `now` (simulation seconds); `sim` is
        the TraCI API (the libsumo module or a TraCI connection)."""
        while self._soonest <= now:
            lane = int(np.argmin(self._next))
            kind = bisect.bisect(self._cumulative, self.rng.random() * self._cumulative[-1])
            speed = min(
                self.rng.uniform(self.start_speed.low, self.start_speed.high),
                self._max_speed[kind],
            )
            sim.vehicle.add(
                f"{kind}.{self._serial}",
                "main",
                typeID=self.fleet[kind].name,
                depart="now",
                departLane=str(lane),
                departPos="base",
                departSpeed=f"{speed:.3f}",
            )
            self._serial += 1
            self._next[lane] += self._gap(self.rates[lane])
            self._soonest = float(self._next.min())
