"""`OnRampMergeEnv`: the paper's on-ramp merge, SUMO traffic around a bicycle-model ego.

Each step: the action moves the ego by `pabal.shield.dynamics.bicycle_step`, its new pose is
written into SUMO (`moveToXY`, exact lateral position) so the traffic reacts to it, SUMO advances
one 0.1 s step, and the env reads all vehicles at once through a context subscription on the ego.
Termination, observation and reward use the env's own analytic road geometry.

Resets reuse the running simulation: the ego goes back to a random state on the ramp (where no
traffic drives) while the mainline traffic keeps flowing. `reset(seed=...)` instead reloads SUMO
with a seed drawn from the env's RNG and warms the traffic up, so a seed fixes the episodes.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal, cast

import gymnasium as gym
import numpy as np

from pabal.env.geometry import (
    colliding,
    corner_points,
    lane_of,
    on_road,
    ramp_coords,
    road_position,
)
from pabal.env.network import RoadGeometry, build_network, cached_text
from pabal.env.observation import (
    OBS_HIGH,
    OBS_LOW,
    SENSING_RANGE,
    TASK_OBS_HIGH,
    TASK_OBS_LOW,
    build_observation,
    fill_slots,
    lane_end_distance,
)
from pabal.env.render import EGO_COLOR
from pabal.env.reward import (
    READINGS,
    Outcome,
    Reading,
    RewardTerms,
    RewardWeights,
    nearest_clearance,
    resolve_weights,
    step_reward,
)
from pabal.env.sim import BACKENDS, SumoError, SumoSession
from pabal.env.traffic import (
    EGO_TYPE,
    FLEET,
    StartSpeed,
    TrafficSource,
    VehicleType,
    resolve_rates,
    vtypes_xml,
)
from pabal.shield.dynamics import ACTION_HIGH, ACTION_LOW, BicycleParams, bicycle_step
from pabal.shield.world import World

EGO_ID = "ego"
GUI_VIEW = "View #0"  # sumo-gui's first view, which follows the ego in render_mode "human"
GUI_ZOOM = 300.0  # percent: the ego and about 60 m around it
SCREENSHOT_TIMEOUT_S = 10.0
# sumo-gui's look: vehicles drawn as cars in their type's colour on a real-world palette.
GUI_SETTINGS = """<viewsettings>
  <scheme name="real world"/>
  <delay value="0"/>
</viewsettings>
"""
CONTEXT_RANGE = 1000.0  # m around the ego: the whole network, so a reset never needs a new query
_REACH = SENSING_RANGE + 15.0  # m: a front this far off can still be a centre within range
_CMD_GET_VEHICLE_VARIABLE, _VAR_SPEED, _VAR_POSITION, _VAR_ANGLE = 0xA4, 0x40, 0x42, 0x43
(_A_LOW, _D_LOW), (_A_HIGH, _D_HIGH) = ACTION_LOW.tolist(), ACTION_HIGH.tolist()
# Initial ego state on the ramp: distance along it (m), offset (m), heading error (rad), speed (m/s)
_INIT_LOW, _INIT_HIGH = np.array([5.0, -0.3, -0.05, 10.0]), np.array([20.0, 0.3, 0.05, 20.0])
_INIT_SPAN = _INIT_HIGH - _INIT_LOW
# A settled merge (task reading): the centre this close to a mainline lane's centreline (the
# body then lies inside that lane), sideways speed below this, for SUCCESS_HOLD steps.
SETTLED_OFFSET, SETTLED_LATERAL_SPEED, SUCCESS_HOLD = 0.9, 1.0, 5
# Exploring starts (`exploring_starts`): the ego's centre from 5 m past the junction to 30 m
# short of the acceleration lane's end, anywhere from that lane's centreline to the first
# mainline lane's, +-0.05 rad off the mainline's direction, 10-25 m/s; no vehicle whose body
# comes within half a lane width of the ego's sideways may be within EXPLORE_GAP_BEHIND m
# behind its centre or EXPLORE_GAP_AHEAD ahead; EXPLORE_TRIES draws, then the ramp.
EXPLORE_PAST_JUNCTION, EXPLORE_BEFORE_END, EXPLORE_HEADING = 5.0, 30.0, 0.05
EXPLORE_SPEED = (10.0, 25.0)
EXPLORE_GAP_BEHIND, EXPLORE_GAP_AHEAD, EXPLORE_TRIES = 30.0, 15.0, 10
SteerCommand = Literal["angle", "rate"]
STEER_COMMANDS: tuple[SteerCommand, ...] = ("angle", "rate")


class OnRampMergeEnv(gym.Env[np.ndarray, np.ndarray]):
    """On-ramp merge into a three-lane highway (see docs/env.md for the full specification).

    Args:
        density: traffic preset, "sparse", "medium" or "dense" (per-lane arrival rates).
        lane_rates: explicit arrival rates per mainline lane (veh/s, rightmost first);
            overrides `density`.
        safety_reward: include r_safe (False: the paper's "without safety evaluation" ablation).
        reading: "task" (default) or "paper": which reading of the paper's reward, state,
            success and timeout (docs/env.md, "Two readings"). "paper" is the literal one: 56-dim
            state, Table 1 in raw units, success on the first step inside the mainline, the
            timeout a truncation; "task" adds the lane-end distance to the state, makes r_safe
            a penalty and r_comfort unit-free, asks a merge to settle in a lane for 0.5 s, and
            ends the episode at the timeout as the failure it is scored as.
        render_mode: None, "rgb_array" (top-down image) or "human" (sumo-gui via TraCI; needs
            a display).
        time_limit: episode length in simulated seconds before the timeout (the paper: 30 s).
        success_heading: largest |heading| (rad) relative to the mainline for a successful merge.
        reward_weights: Table 1 weights, terminal rewards and the d_v cap (default: the
            reading's, `reward.TASK_WEIGHTS` or `RewardWeights()`); a mapping replaces some
            of the reading's (`{"k_c1": -150.0}`).
        geometry: road parameters; a change rebuilds (and caches) the SUMO network.
        fleet: vehicle types and their shares; defaults to `pabal.env.traffic.FLEET`.
        start_speed: range of the uniform start speed of inserted vehicles (m/s).
        lateral_resolution: SUMO sublane width (m), so that traffic sees the ego in every lane
            it overlaps; None uses whole lanes (faster, the ego then occupies one lane).
        backend: "libsumo" (fast, one per process) or "traci" (a SUMO subprocess per env).
        warmup_time: simulated seconds of traffic before the first episode after a (re)load.
        cache_dir: where compiled networks are kept (default ~/.cache/pabal/net).
        steer_rate: the front wheels' largest turning rate (rad/s), an actuator limit the
            paper does not have; the state then ends with the wheel angle applied last, and
            `world()` says which angles are reachable. None (default): any angle every step.
        steer_command: what the action's second element sets: "angle" (the paper's), the
            front wheels' angle; "rate" (needs `steer_rate`), their turn this step, as a share
            of the largest (+-0.7 is a full step of `steer_rate`), so that holding the wheel
            still is the action 0. `controls()` and `command()` translate.
    """

    # gym.make reads metadata off the class, but gym.Env declares it an instance variable.
    metadata: ClassVar[dict[str, Any]] = {  # type: ignore[misc]
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
    }
    # Both spaces are boxes (set in __init__), narrower than gym.Env's Space.
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Box

    def __init__(
        self,
        density: str = "medium",
        lane_rates: Sequence[float] | None = None,
        safety_reward: bool = True,
        render_mode: str | None = None,
        *,
        reading: Reading = "task",
        time_limit: float = 30.0,
        success_heading: float = 0.1,
        reward_weights: RewardWeights | Mapping[str, float] | None = None,
        geometry: RoadGeometry | None = None,
        fleet: Sequence[VehicleType] | None = None,
        start_speed: StartSpeed | None = None,
        lateral_resolution: float | None = 1.875,
        backend: str = "libsumo",
        warmup_time: float = 20.0,
        cache_dir: str | os.PathLike[str] | None = None,
        steer_rate: float | None = None,
        steer_command: SteerCommand = "angle",
        exploring_starts: float = 0.0,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        if render_mode == "human" and not os.environ.get("DISPLAY"):
            raise SumoError("render_mode='human' runs sumo-gui and needs a display ($DISPLAY)")
        if reading not in READINGS:
            raise ValueError(f"reading must be one of {READINGS}, got {reading!r}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if steer_rate is not None and not (math.isfinite(steer_rate) and steer_rate > 0.0):
            raise ValueError(f"steer_rate must be a finite number > 0 (rad/s), got {steer_rate}")
        if steer_command not in STEER_COMMANDS:
            raise ValueError(
                f"steer_command must be one of {STEER_COMMANDS}, got {steer_command!r}"
            )
        if steer_command == "rate" and steer_rate is None:
            raise ValueError(
                'steer_command "rate" turns the wheel in steps of steer_rate: it needs steer_rate'
            )
        share = exploring_starts
        if isinstance(share, bool) or not (isinstance(share, int | float) and 0.0 <= share <= 1.0):
            raise ValueError(
                f"exploring_starts must be a share in [0, 1], got {exploring_starts!r}"
            )
        self.exploring_starts = float(exploring_starts)
        self.render_mode = render_mode
        self.geometry = geometry or RoadGeometry()
        self.rates = resolve_rates(density, lane_rates, self.geometry.main_lanes)
        self.safety_reward = safety_reward
        self.reading = reading
        self.weights = resolve_weights(reading, reward_weights)
        if self.weights.k_dsteer != 0.0 and steer_rate is None:
            raise ValueError(
                "reward_weights.k_dsteer charges the wheel angle's change per step "
                "over steer_rate's largest: it needs steer_rate"
            )
        self.success_hold = SUCCESS_HOLD if reading == "task" else 1
        self.fleet = tuple(fleet or FLEET)
        self.start_speed = start_speed or StartSpeed()
        self.params = BicycleParams()
        self.success_heading = success_heading
        self.max_steps = round(time_limit / self.params.dt)
        self.warmup_steps = round(warmup_time / self.params.dt)
        self.lateral_resolution = lateral_resolution
        self.ego_length, self.ego_width = EGO_TYPE.length, EGO_TYPE.width
        low, high = (TASK_OBS_LOW, TASK_OBS_HIGH) if reading == "task" else (OBS_LOW, OBS_HIGH)
        self.steer_step = None if steer_rate is None else steer_rate * self.params.dt
        self.steer_command = steer_command
        if self.steer_step is not None:
            low, high = np.append(low, np.float32(-1.0)), np.append(high, np.float32(1.0))
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(
            ACTION_LOW.astype(np.float32), ACTION_HIGH.astype(np.float32), dtype=np.float32
        )
        left, right = self.geometry.edges
        self._left_edge, self._right_edge = left.copy(), right.copy()
        self._left_edge.setflags(write=False)
        self._right_edge.setflags(write=False)
        self._dims = [(t.length, t.width) for t in self.fleet]
        files = build_network(self.geometry, None if cache_dir is None else Path(cache_dir))
        self._files = files
        self._vtypes = cached_text(files.directory, "vtypes", ".add.xml", vtypes_xml(self.fleet))
        self.backend = "traci" if render_mode == "human" else backend
        self._session: SumoSession | None = None  # started by the first reset
        self._needs_reload = True
        self._sim_steps = 0
        self._traffic = TrafficSource(self.rates, self.fleet, self.start_speed, self.np_random)
        self._ego = np.zeros(4)
        self._steer = 0.0  # the wheel angle applied last (rad)
        self._results: dict[str, dict[int, Any]] | None = None  # the subscription's, this step
        self._rows: list[tuple[float, ...]] = []
        self._lanes: list[int] = []
        self._outcome = Outcome.RUNNING
        self._steps = 0
        self._settled = 0  # consecutive steps of a settled merge
        self._distance = 0.0
        self._episode_over = True
        self._exploring = False  # this episode began at an exploring start
        self._step_due = 0.0  # monotonic time of the next step in sumo-gui

    # --- SUMO plumbing -------------------------------------------------------------------------

    def sumo_args(self, seed: int) -> list[str]:
        """The SUMO command line (without the binary) this env runs with."""
        args = [
            "-n", str(self._files.net),
            "-r", str(self._files.directory / "merge.rou.xml"),
            "-a", str(self._vtypes),
            "--step-length", f"{self.params.dt}",
            "--seed", str(seed),
            "--no-step-log", "true",
            "--no-warnings", "true",
            "--duration-log.disable", "true",
            "--xml-validation", "never",
            "--collision.action", "none",
            "--time-to-teleport", "-1",
            "--max-depart-delay", "5",
            "--step-method.ballistic", "true",
        ]  # fmt: skip
        if self.lateral_resolution is not None:
            args += ["--lateral-resolution", f"{self.lateral_resolution}"]
        if self.render_mode == "human":
            # No --delay: the warm-up runs at full speed; the env keeps the episode to real time.
            settings = cached_text(self._files.directory, "gui", ".xml", GUI_SETTINGS)
            args += ["--start", "true", "--quit-on-end", "true", "--window-size", "1280,800"]
            args += ["--gui-settings-file", str(settings)]
        return args

    @property
    def _api(self) -> Any:
        if self._session is None or self._session.api is None:
            raise SumoError("SUMO is not running: the env was closed or never reset")
        return self._session.api

    def _reload(self) -> None:
        """Restart SUMO with a seed from the env's RNG and warm the traffic up."""
        seed = int(self.np_random.integers(2**31 - 1))
        if self._session is None:
            self._open(seed)
        else:
            try:
                self._session.load(self.sumo_args(seed))
            except Exception:
                self._session.close()
                self._open(seed)
        self._sim_steps = 0
        self._traffic = TrafficSource(self.rates, self.fleet, self.start_speed, self.np_random)
        self._traffic.restart(0.0)
        for _ in range(self.warmup_steps):
            self._advance()
        api = self._api
        api.vehicle.add(EGO_ID, "ramp", typeID=EGO_TYPE.name, depart="now")
        api.vehicle.setSpeedMode(EGO_ID, 0)
        api.vehicle.setLaneChangeMode(EGO_ID, 0)
        self._place_ego(self._ego.tolist())
        self._advance()
        api.vehicle.subscribeContext(
            EGO_ID,
            _CMD_GET_VEHICLE_VARIABLE,
            CONTEXT_RANGE,
            [_VAR_POSITION, _VAR_ANGLE, _VAR_SPEED],
        )
        if self.render_mode == "human":
            self._dress_gui()
        self._needs_reload = False

    def _dress_gui(self) -> None:
        """Colour the vehicles as `render` does and follow the ego in sumo-gui."""
        api = self._api
        for vtype in self.fleet:
            api.vehicletype.setColor(vtype.name, _rgba(vtype.color))
        api.vehicle.setColor(EGO_ID, _rgba(EGO_COLOR))
        api.gui.trackVehicle(GUI_VIEW, EGO_ID)
        api.gui.setZoom(GUI_VIEW, GUI_ZOOM)

    def _open(self, seed: int) -> None:
        self._session = SumoSession(
            self.sumo_args(seed), backend=self.backend, gui=self.render_mode == "human"
        )

    def _advance(self) -> None:
        api = self._api
        self._traffic.emit(api, self._sim_steps * self.params.dt)
        api.simulationStep()
        self._sim_steps += 1
        self._results = None

    def _place_ego(self, ego: Sequence[float]) -> None:
        x, y, phi, _ = ego
        half = 0.5 * self.ego_length
        self._api.vehicle.moveToXY(
            EGO_ID,
            "",
            -1,
            x + half * math.cos(phi),
            y + half * math.sin(phi),
            90.0 - math.degrees(phi),
            2,
        )

    def _read_traffic(
        self, reach: float = _REACH
    ) -> tuple[list[tuple[float, ...]], list[int], list[int]]:
        """Vehicles whose front is within `reach` of the ego's x, as rows [x, y, phi, v, length,
        width] (centres), with their type indices and cross-section lanes. The default reach
        covers every vehicle the observation, the reward, the collision test or `world()` can
        use; the rest of the road is skipped to keep the per-step cost down."""
        if self._results is None:  # fetched once per simulation step: a reset reads it again
            self._results = self._api.vehicle.getContextSubscriptionResults(EGO_ID)
        results = self._results
        g, dims, ego_x = self.geometry, self._dims, float(self._ego[0])
        cos, sin, radians = math.cos, math.sin, math.radians
        rows: list[tuple[float, ...]] = []
        kinds: list[int] = []
        low, high = ego_x - reach, ego_x + reach
        for vid, var in results.items():
            fx, fy = var[_VAR_POSITION]
            if not low <= fx <= high or vid == EGO_ID:
                continue
            kind = int(vid.partition(".")[0])
            length, width = dims[kind]
            phi = radians(90.0 - var[_VAR_ANGLE])
            half = 0.5 * length
            y = fy - half * sin(phi)
            rows.append((fx - half * cos(phi), y, phi, var[_VAR_SPEED], length, width))
            kinds.append(kind)
        return rows, kinds, [lane_of(g, row[1]) for row in rows]

    # --- episode logic -------------------------------------------------------------------------

    def _initial_state(self) -> np.ndarray:
        """Random ego state on the ramp: 5-20 m along it, +-0.3 m off its centreline, +-0.05 rad
        off its direction, 10-20 m/s."""
        g = self.geometry
        # uniform(_INIT_LOW, _INIT_HIGH) bit for bit (the same draws, the same arithmetic),
        # without its broadcasting, which cost more than the rest of a reset.
        u = self.np_random.random(4)
        along, offset, heading, speed = (_INIT_LOW + _INIT_SPAN * u).tolist()
        x, y = g.ramp_point(along, offset).tolist()
        return np.array([x, y, g.ramp_angle + heading, speed])

    def _explores(self) -> bool:
        """Whether this reset is an exploring start (draws from the RNG only when enabled)."""
        return self.exploring_starts > 0.0 and self.np_random.random() < self.exploring_starts

    def _explore_start(self) -> bool:
        """Move the ego to a random merge-zone state clear of traffic; False if none is found
        (the ego stays on the ramp)."""
        g = self.geometry
        (v_low, v_high), x_high = EXPLORE_SPEED, g.accel_end_x - EXPLORE_BEFORE_END
        low = [g.merge_x + EXPLORE_PAST_JUNCTION, g.accel_center_y, -EXPLORE_HEADING, v_low]
        high = [x_high, g.lane_center_y(1), EXPLORE_HEADING, v_high]
        rows, _, _ = self._read_traffic(reach=math.inf)
        for _ in range(EXPLORE_TRIES):
            x, y, phi, v = self.np_random.uniform(low, high).tolist()
            if not any(self._in_the_way(x, y, row) for row in rows):
                self._ego = np.array([x, y, phi, v])
                self._place_ego(self._ego.tolist())
                return True
        return False

    def _in_the_way(self, x: float, y: float, row: Sequence[float]) -> bool:
        """Whether a vehicle row's body comes within half a lane width of the ego's at (x, y)
        sideways, within the gaps behind and ahead of it."""
        reach = 0.5 * (self.ego_width + row[5])
        return abs(row[1] - y) < reach + 0.5 * self.geometry.lane_width and (
            -EXPLORE_GAP_BEHIND < row[0] - x < EXPLORE_GAP_AHEAD
        )

    def _check_outcome(self, ego: Sequence[float]) -> Outcome:
        """Collision first, then leaving the road, then success, then the timeout. Success is
        `success_hold` consecutive steps of `_merged` (one in the paper's reading)."""
        g = self.geometry
        x, y, phi, _ = ego
        if colliding(ego, self.ego_length, self.ego_width, self._rows) >= 0:
            return Outcome.COLLISION
        corners = corner_points(x, y, phi, self.ego_length, self.ego_width)
        outside = [(cx, cy) for cx, cy in corners if not on_road(g, cx, cy)]
        if outside:
            if any(cx >= g.accel_end_x and cy < g.main_right_y for cx, cy in outside):
                return Outcome.ACCEL_LANE_END
            return Outcome.OFF_ROAD
        self._settled = self._settled + 1 if self._merged(ego, corners) else 0
        if self._settled >= self.success_hold:
            return Outcome.SUCCESS
        if self._steps >= self.max_steps:
            return Outcome.TIMEOUT
        return Outcome.RUNNING

    def _merged(self, ego: Sequence[float], corners: Sequence[tuple[float, float]]) -> bool:
        """Past the junction, every corner on the mainline and heading along it; in the task
        reading also near a lane's centreline and hardly moving sideways."""
        g = self.geometry
        x, y, phi, v = ego
        heading = math.remainder(phi, math.tau)
        if ramp_coords(g, x, y)[0] < g.ramp_length or abs(heading) > self.success_heading:
            return False
        if min(cy for _, cy in corners) < g.main_right_y:
            return False
        if self.reading == "paper":
            return True
        lane = lane_of(g, y)
        offset = y - g.lane_center_y(lane)
        sideways = abs(v * math.sin(heading))
        return lane >= 1 and abs(offset) <= SETTLED_OFFSET and sideways <= SETTLED_LATERAL_SPEED

    def _observe(
        self,
        ego: Sequence[float],
        outcome: Outcome,
        prev_phi: float,
        action: Sequence[float],
        steer_change: float = 0.0,
    ) -> tuple[np.ndarray, RewardTerms, int]:
        g, rows = self.geometry, self._rows
        x, y, phi, v = ego
        pos = road_position(g, x, y, phi)
        slots = fill_slots(x, pos.lane, g.main_lanes, rows, self._lanes)
        extra = []
        if self.reading == "task":
            extra.append(lane_end_distance(g.accel_end_x, x))
        if self.steer_step is not None:
            extra.append(self._steer / _D_HIGH)
        space = self.observation_space
        obs = build_observation(
            pos, ego, self.ego_length, self.ego_width, rows, slots, extra, (space.low, space.high)
        )
        seen = [(rows[j][0] - x, rows[j][1] - y, rows[j][4], rows[j][5]) for j in slots if j >= 0]
        d_v, d_safe = nearest_clearance(seen, self.ego_length, self.ego_width)
        terms = step_reward(
            self.weights,
            outcome=outcome,
            d_v=d_v,
            d_safe=d_safe,
            d_m=0.0 if pos.on_ramp else pos.d_m,  # see docs/env.md, "Reward"
            heading=pos.heading,
            d_c=pos.d_c,
            speed=v,
            yaw_rate=(phi - prev_phi) / self.params.dt,
            steer=action[1],
            accel=action[0],
            steer_change=steer_change,
            safety=self.safety_reward,
            reading=self.reading,
        )
        return obs, terms, pos.lane

    def _info(self, terms: RewardTerms, lane: int) -> dict[str, Any]:
        return {
            "outcome": self._outcome.value,
            "is_success": self._outcome is Outcome.SUCCESS,
            "distance": self._distance,
            "reward_terms": terms.as_dict(),
            "ego_state": self._ego.copy(),
            "lane": lane,
            "sim_time": self._steps * self.params.dt,
            "exploring_start": self._exploring,
        }

    # --- gymnasium API -------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode.

        On a running simulation this costs no SUMO step: the traffic is the one the last step
        left, and the ego's jump back to the ramp takes effect at the next step (nobody drives
        on the ramp, so the jump disturbs no one; an exploring start lands clear of traffic).

        options:
            "ego_state": [x, y, phi, v] to start from instead of a random ramp state (or
                an exploring start's).
            "vehicles": sequence of (type name, mainline lane 1..3, centre x (m), speed (m/s))
                placed on the road for this episode (forces a reload, so the rest of the traffic
                is the seeded warm-up traffic; use lane_rates=(0, 0, 0) for an empty road).
        """
        super().reset(seed=seed)
        options = options or {}
        ego_state = options.get("ego_state")
        self._ego = self._initial_state() if ego_state is None else _finite_state(ego_state)
        placed = self._vehicle_kinds(options.get("vehicles", ()))
        try:
            if seed is not None or self._needs_reload or "vehicles" in options:
                self._reload()
                self._place_vehicles(placed)
                self._place_ego(self._ego.tolist())
                self._advance()
            self._exploring = seed is None and ego_state is None and self._explores()
            if self._exploring:
                self._exploring = self._explore_start()
            self._rows, _, self._lanes = self._read_traffic()
        except SumoError:
            raise
        except Exception as err:
            self._needs_reload = True
            raise SumoError(f"SUMO failed during reset: {err}") from err
        self._steps, self._settled, self._distance, self._steer = 0, 0, 0.0, 0.0
        self._outcome = Outcome.RUNNING
        self._episode_over = False
        ego = self._ego.tolist()
        obs, terms, lane = self._observe(ego, Outcome.RUNNING, ego[2], (0.0, 0.0))
        return obs, self._info(terms, lane)

    def _vehicle_kinds(
        self, vehicles: Sequence[tuple[str, int, float, float]]
    ) -> list[tuple[int, int, float, float]]:
        """Validate `options["vehicles"]`, naming types by their index in the fleet."""
        names = [t.name for t in self.fleet]
        lanes = self.geometry.main_lanes
        placed = []
        for name, lane, x, speed in vehicles:
            if name not in names or not 1 <= lane <= lanes:
                raise ValueError(
                    f"vehicle {(name, lane, x, speed)}: the type must be one of {names} and the "
                    f"lane one of 1..{lanes}"
                )
            placed.append((names.index(name), lane, float(x), float(speed)))
        return placed

    def _place_vehicles(self, vehicles: Sequence[tuple[int, int, float, float]]) -> None:
        api, g = self._api, self.geometry
        for n, (kind, lane, x, speed) in enumerate(vehicles):
            vid = f"{kind}.placed{n}"
            vtype = self.fleet[kind]
            api.vehicle.add(vid, "main", typeID=vtype.name, depart="now", departSpeed=f"{speed}")
            front = x + 0.5 * vtype.length
            api.vehicle.moveToXY(vid, "", lane, front, g.lane_center_y(lane), 90.0, 1)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance 0.1 s. Actions outside the action space are clipped into it, and with
        `steer_rate` a wheel angle out of reach to the nearest reachable one; NaN or inf raise
        ValueError."""
        if self._episode_over:
            raise RuntimeError("the episode is over (or never started): call reset() first")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) = [a_x, delta], got {a.shape}")
        accel, command = a.tolist()
        if not (math.isfinite(accel) and math.isfinite(command)):
            raise ValueError(f"action must be finite, got {[accel, command]}")
        steer = self._wheel_angle(command)
        low, high = self._steer_bounds()
        clipped = (min(max(accel, _A_LOW), _A_HIGH), min(max(steer, low), high))
        change = 0.0 if self.steer_step is None else (clipped[1] - self._steer) / self.steer_step
        self._steer = clipped[1]
        prev = self._ego
        self._ego = bicycle_step(prev, clipped, self.params)
        ego = self._ego.tolist()
        self._steps += 1
        self._distance += math.hypot(ego[0] - prev[0], ego[1] - prev[1])
        try:
            self._place_ego(ego)
            self._advance()
            self._rows, _, self._lanes = self._read_traffic()
            self._outcome = self._check_outcome(ego)
        except Exception as err:
            self._needs_reload = self._episode_over = True
            raise SumoError(f"SUMO failed during step {self._steps}: {err}") from err
        obs, terms, lane = self._observe(ego, self._outcome, float(prev[2]), clipped, change)
        timeout = self._outcome is Outcome.TIMEOUT
        truncated = timeout and self.reading == "paper"
        terminated = self._outcome is not Outcome.RUNNING and not truncated
        self._episode_over = terminated or truncated
        if self.render_mode == "human":
            self._keep_real_time()
        return obs, terms.total, terminated, truncated, self._info(terms, lane)

    def _keep_real_time(self) -> None:
        """In sumo-gui, one step per dt of wall clock, as the simulation would look."""
        now = time.monotonic()
        if self._step_due > now:
            time.sleep(self._step_due - now)
        self._step_due = max(self._step_due, now) + self.params.dt

    def controls(self, action: np.ndarray) -> np.ndarray:
        """[a_x, delta] that `action` commands now, in the shield's units (before the env clips
        them into reach): the action itself, or with steer_command "rate" the wheel angle its
        turn leads to."""
        a = np.asarray(action, dtype=np.float64)
        return np.array([a[0], self._wheel_angle(float(a[1]))])

    def _wheel_angle(self, command: float) -> float:
        """The wheel angle the action's second element commands (before clipping)."""
        if self.steer_command == "angle":
            return command
        return self._steer + command / _D_HIGH * self.steer_step

    def command(self, controls: np.ndarray) -> np.ndarray:
        """The action that commands `controls` ([a_x, delta]) now: `controls()`'s inverse."""
        c = np.asarray(controls, dtype=np.float64)
        if self.steer_command == "angle":
            return c
        return np.array([c[0], (c[1] - self._steer) / self.steer_step * _D_HIGH])

    def _steer_bounds(self) -> tuple[float, float]:
        """The wheel angles reachable this step: the action space's, narrowed by `steer_rate`."""
        if self.steer_step is None:
            return _D_LOW, _D_HIGH
        low = min(max(self._steer - self.steer_step, _D_LOW), _D_HIGH)
        high = min(max(self._steer + self.steer_step, _D_LOW), _D_HIGH)
        return low, high

    def world(self) -> World:
        """The current world near the ego, in plain numpy, for `pabal.shield`.

        `others` holds every vehicle whose centre is within SENSING_RANGE of the ego's. The edges
        are the fixed boundary polylines of the drivable area (`RoadGeometry.edges`); near the
        ego they are the ramp's edges on the ramp, the mainline's left edge and the acceleration
        lane's right edge (ending in the wall at the lane's end) in the merge zone, and the
        mainline's edges beyond.
        """
        return World(
            ego_state=self._ego.copy(),
            ego_length=self.ego_length,
            ego_width=self.ego_width,
            others=self._nearby(),
            left_edge=self._left_edge,
            right_edge=self._right_edge,
            params=self.params,
            reachable=self._reachable(),
        )

    def _reachable(self) -> tuple[np.ndarray, np.ndarray] | None:
        if self.steer_step is None:
            return None
        low, high = self._steer_bounds()
        return np.array([_A_LOW, low]), np.array([_A_HIGH, high])

    def _nearby(self) -> np.ndarray:
        others = np.array(self._rows, dtype=np.float64).reshape(-1, 6)
        x, y = self._ego[0], self._ego[1]
        return others[np.hypot(others[:, 0] - x, others[:, 1] - y) <= SENSING_RANGE]

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from pabal.env.render import draw

        rows, kinds, _ = self._read_traffic(reach=math.inf)
        return draw(
            self.geometry,
            self._ego,
            (self.ego_length, self.ego_width),
            rows,
            [self.fleet[k].color for k in kinds],
            self._outcome.value,
        )

    def screenshot(self, path: str | os.PathLike[str]) -> None:
        """Save sumo-gui's view of the scene as it ended (render_mode "human") to an image file.

        SUMO writes it after one more simulation step, so it is taken only once the episode is
        over, when that step changes nothing the env still reads."""
        if self.render_mode != "human":
            raise RuntimeError("screenshot() needs render_mode='human' (sumo-gui)")
        if not self._episode_over:
            raise RuntimeError("screenshot() is taken once the episode is over")
        api = self._api
        target = Path(path)
        target.unlink(missing_ok=True)
        api.gui.screenshot(GUI_VIEW, os.fspath(target))
        api.simulationStep()
        deadline = time.monotonic() + SCREENSHOT_TIMEOUT_S  # sumo-gui writes it on its own thread
        while not (target.exists() and target.stat().st_size) and time.monotonic() < deadline:
            time.sleep(0.05)
        if not target.exists():
            raise SumoError(f"sumo-gui did not write {target}")

    def close(self) -> None:
        """Stop SUMO; a later `reset` starts it again."""
        if self._session is not None:
            self._session.close()
            self._session = None
        self._results = None
        self._needs_reload = self._episode_over = True
        super().close()


def base_env(env: gym.Env) -> OnRampMergeEnv:
    """The `OnRampMergeEnv` under `env`'s wrappers, for an env made as `pabal/OnRampMerge-v0`."""
    return cast(OnRampMergeEnv, env.unwrapped)


def _rgba(color: Sequence[float]) -> tuple[int, int, int, int]:
    r, g, b = (round(255 * c) for c in color)
    return (r, g, b, 255)


def _finite_state(state: Sequence[float]) -> np.ndarray:
    s = np.asarray(state, dtype=np.float64)
    if s.shape != (4,) or not np.isfinite(s).all():
        raise ValueError(f"ego_state must be 4 finite numbers [x, y, phi, v], got {state}")
    return s
