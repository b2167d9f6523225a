"""A MAVLink vehicle simulator: the PX4 side of what MAVSDK needs for offboard flights.

Each `SimVehicle` is one multicopter that speaks MAVLink 2 over UDP on 127.0.0.1 the way
a PX4 SITL instance does: it *sends* to a port on which MAVSDK listens
(``udpin://127.0.0.1:<port>``) and answers whoever talks back.  It provides:

* HEARTBEAT with PX4's autopilot/type and custom modes (main mode << 16 | sub mode << 24);
* SYS_STATUS with sensor and pre-arm health bits (MAVSDK's ``health()``/``is_armable``),
  GPS_RAW_INT, HOME_POSITION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE,
  EXTENDED_SYS_STATE (landed state), at rates MAVSDK may change with
  MAV_CMD_SET_MESSAGE_INTERVAL, and on demand through MAV_CMD_REQUEST_MESSAGE;
* COMMAND_ACK for arm/disarm, takeoff, land, set-mode and message requests, and a small
  parameter table (MAVSDK sets MIS_TAKEOFF_ALT for ``set_takeoff_altitude``);
* PX4's offboard rules: switching to offboard is refused unless velocity setpoints are
  streaming (one within the vehicle's `offboard_loss`, PX4's COM_OF_LOSS_T, default
  `OFFBOARD_LOSS_S` = 0.5 s), and in offboard a gap of `offboard_loss` in the setpoints
  drops the vehicle to hold (AUTO.LOITER) at its position.

Dynamics are not an integrator: the horizontal velocity follows the velocity target
through the one vehicle model of the project (`estimation.vehicle`, by default the model
identified from real PX4 SIH data, ``scenarios/vehicles/px4-sih.toml``: dead time, a fast
and a slow mode, the wander of PX4's own velocity estimate that moves the vehicle under a
zero command, and the reported position's own error), the vertical one through
`VERTICAL_PX4_SIH` (first order, with its wander: with a zero down-velocity the height
drifts by metres, so the runtime needs its own altitude hold; ``sink_rate`` adds a
constant drift).  LOCAL_POSITION_NED and GLOBAL_POSITION_INT report the model's
reported position (plus white ``position_noise``) and velocity.  ``drop_link()``
silences the vehicle both ways (a lost radio), while it keeps flying under PX4's own
rules.  Many vehicles share one `SimFleet` thread.
"""

from __future__ import annotations

import math
import os
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Iterable, Optional, Sequence

os.environ.setdefault("MAVLINK20", "1")
import numpy as np
from pymavlink.dialects.v20 import common as mav

from analysis.scenario import PRESET_DIR
from estimation.vehicle import VehicleDynamics, VehicleModel

from .clock import Clock, RealClock

DEFAULT_MODEL_FILE = PRESET_DIR / "vehicles" / "px4-sih.toml"
# PX4 SIH's vertical response (../shared/px4-sih README, alt_hold): FOPDT K 1.03–1.13,
# τ 0.09–0.15 s, θ 0.13–0.27 s; its height estimate's velocity error 0.17 m/s RMS.
VERTICAL_PX4_SIH = VehicleModel(model="lag", gain=1.05, delay=0.2, tau_fast=0.12, alpha=1.0, wander_std=0.17,
                                wander_tau=3.0, source="px4-sih README: alt_hold FOPDT, EKF vd error")


def default_vehicle_model() -> VehicleModel:
    """The horizontal model identified from the shared PX4 SIH data (formsafe identify)."""
    import tomllib

    return VehicleModel.from_dict(tomllib.loads(DEFAULT_MODEL_FILE.read_text())["vehicle"])

# PX4 custom modes (px4_custom_mode.h): main mode in bits 16-23, sub mode in bits 24-31.
MAIN_MANUAL, MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 1, 3, 4, 6
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_LAND = 1, 2, 3, 6
OFFBOARD_LOSS_S = 0.5  # PX4 COM_OF_LOSS_T as stated in the brief: hold after 0.5 s without setpoints
KEEP_ALIVE_S = 0.5  # real seconds: MAVSDK reports a system lost after 3 s of real time without a heartbeat

_SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_BATTERY
)
_VEL_ONLY_MASK_BITS = 0b111  # position x,y,z ignored: a velocity setpoint
_POSITION_KIND = {"LOCAL_POSITION_NED": "ned", "GLOBAL_POSITION_INT": "global"}  # flight.clock.POSITION_KINDS

# Default stream rates in Hz (PX4's onboard link streams these and more).
DEFAULT_RATES = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 2.0, "GPS_RAW_INT": 2.0, "HOME_POSITION": 1.0,
    "EXTENDED_SYS_STATE": 5.0, "ATTITUDE": 10.0, "LOCAL_POSITION_NED": 30.0, "GLOBAL_POSITION_INT": 30.0,
}
_MSG_NAME_BY_ID = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT", mav.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT", mav.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE", mav.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
}


@dataclass
class VehicleConfig:
    """One simulated vehicle.

    port: the UDP port on 127.0.0.1 where MAVSDK listens (``udpin://127.0.0.1:<port>``).
    system_id: its MAVLink system id (PX4 SITL instance k uses k + 1); must differ
    between vehicles that share one MAVSDK instance.
    home: (latitude deg, longitude deg, altitude m AMSL) of its home and local origin.
    start_ned: initial position (north, east, down) in its local frame, metres.
    model: the horizontal vehicle model (None: `default_vehicle_model()`, PX4 SIH);
    vertical: the vertical one (None: `VERTICAL_PX4_SIH`); an integrator model makes an
    ideal vehicle (velocity = target at once).
    position_noise: std of the white noise on the reported position, m (e.g. the
    scenario's σ_x, so that flights see Assumption 1's measurement noise).
    seed: seed of the vehicle's own random stream (wander, errors, noise).
    sink_rate: vertical speed (m/s, positive down) added to the target in the air: a
    constant altitude drift on top of the vertical wander.
    max_speed / max_climb: PX4's own limits on horizontal / vertical speed, m/s.
    healthy: False keeps the pre-arm and position health bits off (never armable).
    accept_arm: False answers MAV_CMD_COMPONENT_ARM_DISARM with DENIED.
    accept_offboard: False answers a switch to offboard with DENIED even with setpoints.
    drive_velocity: (north, east) m/s: a ground rover driving its own plan at this constant
    velocity whatever it is told (the paper's rover leader); None: a multicopter.
    ack_delay: seconds between acting on a command and its COMMAND_ACK (a slow autopilot or
    link; MAVSDK resends a command after 0.5 s without an ACK, so keep it below that).
    offboard_loss: PX4's COM_OF_LOSS_T, s: the setpoint gap after which offboard falls
    back to hold (tests of a flight on a busy machine give it room; the rule's own tests
    keep PX4's 0.5 s).
    """

    port: int
    system_id: int = 1
    home: tuple[float, float, float] = (42.2936, -83.7101, 270.0)
    start_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    model: Optional[VehicleModel] = None
    vertical: Optional[VehicleModel] = None
    position_noise: float = 0.0
    seed: Optional[int] = None
    sink_rate: float = 0.0
    max_speed: float = 5.0
    max_climb: float = 2.0
    takeoff_altitude: float = 2.5
    land_speed: float = 0.7
    healthy: bool = True
    accept_arm: bool = True
    accept_offboard: bool = True
    drive_velocity: Optional[tuple[float, float]] = None
    offboard_loss: float = OFFBOARD_LOSS_S
    ack_delay: float = 0.0
    rates: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES))

    def __post_init__(self) -> None:
        if not (1 <= int(self.port) <= 65535):
            raise ValueError(f"port = {self.port}: must be a UDP port 1..65535")
        if not (1 <= int(self.system_id) <= 254):
            raise ValueError(f"system_id = {self.system_id}: MAVLink system ids are 1..254")
        lat, lon, _alt = self.home
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError(f"home = {self.home}: latitude must be in [-90, 90], longitude in [-180, 180]")
        for name in ("max_speed", "max_climb", "takeoff_altitude", "land_speed", "offboard_loss"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value}: must be a positive finite number")
        if not (math.isfinite(self.ack_delay) and 0.0 <= self.ack_delay < 0.5):
            raise ValueError(f"ack_delay = {self.ack_delay}: must be in [0, 0.5) s (MAVSDK resends after 0.5 s)")
        if not math.isfinite(self.sink_rate):
            raise ValueError(f"sink_rate = {self.sink_rate}: must be finite")
        if self.seed is not None and not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed = {self.seed}: must be an integer ≥ 0 (a numpy.random.Generator seed)")
        if not (math.isfinite(self.position_noise) and self.position_noise >= 0):
            raise ValueError(f"position_noise = {self.position_noise}: must be a finite number ≥ 0")
        if self.model is None:
            self.model = default_vehicle_model()
        if self.vertical is None:
            self.vertical = VERTICAL_PX4_SIH


class SimVehicle:
    """State machine and dynamics of one simulated PX4 multicopter (driven by `SimFleet`)."""

    def __init__(self, config: VehicleConfig, clock: Optional[Clock] = None):
        self.cfg = config
        self.clock = clock if clock is not None else RealClock()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mav.MAVLink(None, srcSystem=config.system_id, srcComponent=mav.MAV_COMP_ID_AUTOPILOT1)
        self.mav.robust_parsing = True
        self.peer: Optional[tuple[str, int]] = None  # where replies go once MAVSDK has spoken
        self.lock = threading.Lock()
        self.t0 = self.clock.now()
        self.rng = np.random.default_rng(config.seed)
        start = np.array(config.start_ned, dtype=float)
        self.horizontal = VehicleDynamics(config.model, [[start[1], start[0]]], self.rng)  # world x east, y north
        self.vertical = VehicleDynamics(config.vertical, [[start[2]]], self.rng)
        self.pos = start
        self.vel = np.zeros(3)
        self.v_cmd = np.zeros(3)
        self.hold_pos = self.pos.copy()
        self.armed = False
        self.main_mode, self.sub_mode = MAIN_AUTO, SUB_AUTO_LOITER
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self.takeoff_target = config.takeoff_altitude
        self.last_setpoint = -math.inf
        self.landed_since: Optional[float] = None
        self.link_up = True
        self.intervals = {name: 1.0 / hz for name, hz in config.rates.items() if hz > 0}
        self.next_send = {name: 0.0 for name in self.intervals}
        self.params = {"MIS_TAKEOFF_ALT": config.takeoff_altitude, "COM_OF_LOSS_T": config.offboard_loss,
                       "MPC_XY_VEL_MAX": config.max_speed}
        self.received: dict[str, int] = {}  # message counts, for tests and debugging
        self.commands: list[int] = []  # MAV_CMD ids received, in order
        self.nonfinite_setpoints = 0  # setpoints with a NaN/inf velocity received (ignored)
        self.offboard_exits = 0  # times PX4's setpoint-loss rule dropped offboard
        self.pending_acks: list[tuple[float, mav.MAVLink_message]] = []  # (due, ACK) with ack_delay

    # ---- link ---------------------------------------------------------------------------------
    def drop_link(self) -> None:
        """Lose the radio link: send nothing and ignore everything from now on."""
        self.link_up = False

    def restore_link(self) -> None:
        self.link_up = True

    def close(self) -> None:
        self.sock.close()

    def _send(self, msg: mav.MAVLink_message) -> None:
        if not self.link_up:
            return
        try:
            self.sock.sendto(msg.pack(self.mav), self.peer or ("127.0.0.1", self.cfg.port))
        except OSError:
            return  # nobody listening yet (ICMP port unreachable): PX4 keeps sending too
        kind = _POSITION_KIND.get(msg.get_type())
        if kind is not None:  # a lockstep clock waits until the runtime has read it
            self.clock.sent(self.cfg.system_id, kind)
        elif msg.get_type() == "HEARTBEAT":
            self.heartbeat_real = time.monotonic()

    def keep_alive(self) -> None:
        """A heartbeat when none went out for KEEP_ALIVE_S of real time: while a lockstep clock
        waits for the runtime, simulated time stands still, and MAVSDK (which counts real time)
        must not take the pause for a lost link."""
        if time.monotonic() - getattr(self, "heartbeat_real", -math.inf) > KEEP_ALIVE_S:
            self._send(self._build("HEARTBEAT", self.clock.now()))

    def poll(self, now: float) -> None:
        """Read and handle every datagram waiting on the socket."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if not self.link_up:
                continue
            self.peer = addr
            for msg in self.mav.parse_buffer(data) or []:
                self._handle(msg, now)

    # ---- modes ----------------------------------------------------------------------------------
    @property
    def custom_mode(self) -> int:
        return (self.main_mode << 16) | (self.sub_mode << 24)

    @property
    def in_offboard(self) -> bool:
        return self.main_mode == MAIN_OFFBOARD

    def _hold_here(self) -> None:
        self.main_mode, self.sub_mode = MAIN_AUTO, SUB_AUTO_LOITER
        self.hold_pos = self.pos.copy()

    def _setpoints_streaming(self, now: float) -> bool:
        return now - self.last_setpoint < self.params["COM_OF_LOSS_T"]  # set at start, writable like PX4's

    # ---- message handling -------------------------------------------------------------------------
    def _handle(self, msg: mav.MAVLink_message, now: float) -> None:
        kind = msg.get_type()
        self.received[kind] = self.received.get(kind, 0) + 1
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system in (0, self.cfg.system_id):
                self._command(msg, now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system in (0, self.cfg.system_id):
                self._setpoint(msg, now)
        elif kind == "PARAM_SET":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
            self.params[name] = float(msg.param_value)
            self._send_param(name)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
            if name in self.params:
                self._send_param(name)
        elif kind == "PARAM_REQUEST_LIST":
            for name in self.params:
                self._send_param(name)

    def _send_param(self, name: str) -> None:
        names = list(self.params)
        self._send(mav.MAVLink_param_value_message(name.encode(), float(self.params[name]),
                                                    mav.MAV_PARAM_TYPE_REAL32, len(names), names.index(name)))

    def _ack(self, command: int, result: int) -> None:
        ack = mav.MAVLink_command_ack_message(command, result, 0, 0, 0, 0)
        if self.cfg.ack_delay > 0.0:  # acted on now, answered later (sent by send_due)
            self.pending_acks.append((self.clock.now() + self.cfg.ack_delay, ack))
        else:
            self._send(ack)

    def _command(self, msg: mav.MAVLink_message, now: float) -> None:
        cmd = msg.command
        self.commands.append(cmd)
        ok, denied = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            self._ack(cmd, self._arm(msg.param1 > 0.5, now))
        elif cmd == mav.MAV_CMD_NAV_TAKEOFF:
            self._ack(cmd, self._takeoff(msg, now))
        elif cmd == mav.MAV_CMD_NAV_LAND:
            if self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND:
                self._ack(cmd, ok)
            else:
                self.main_mode, self.sub_mode = MAIN_AUTO, SUB_AUTO_LAND
                self.landed_state = mav.MAV_LANDED_STATE_LANDING
                self._ack(cmd, ok)
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            self._ack(cmd, self._set_mode(int(msg.param2), int(msg.param3), now))
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(cmd, self._set_interval(int(msg.param1), msg.param2))
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            name = _MSG_NAME_BY_ID.get(int(msg.param1))
            self._ack(cmd, ok if name else mav.MAV_RESULT_UNSUPPORTED)
            if name:
                self._send(self._build(name, now))
        elif cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._ack(cmd, denied)
        else:
            self._ack(cmd, mav.MAV_RESULT_UNSUPPORTED)

    def _arm(self, arm: bool, now: float) -> int:
        if not arm:
            if self.landed_state != mav.MAV_LANDED_STATE_ON_GROUND:
                return mav.MAV_RESULT_DENIED  # PX4 refuses to disarm in the air without force
            self.armed = False
            return mav.MAV_RESULT_ACCEPTED
        if not (self.cfg.healthy and self.cfg.accept_arm):
            return mav.MAV_RESULT_DENIED
        self.armed = True
        self.landed_since = now  # auto-disarm if it never takes off
        self._hold_here()
        return mav.MAV_RESULT_ACCEPTED

    def _takeoff(self, msg: mav.MAVLink_message, now: float) -> int:
        if not self.armed:
            return mav.MAV_RESULT_DENIED
        target = self.params.get("MIS_TAKEOFF_ALT", self.cfg.takeoff_altitude)
        self.takeoff_target = float(target)
        self.main_mode, self.sub_mode = MAIN_AUTO, SUB_AUTO_TAKEOFF
        self.landed_state = mav.MAV_LANDED_STATE_TAKEOFF
        self.landed_since = None
        return mav.MAV_RESULT_ACCEPTED

    def _set_mode(self, main: int, sub: int, now: float) -> int:
        if main == MAIN_OFFBOARD:
            if not (self.cfg.accept_offboard and self._setpoints_streaming(now)):
                return mav.MAV_RESULT_DENIED  # PX4: no offboard without a live setpoint stream
            self.main_mode, self.sub_mode = MAIN_OFFBOARD, 0
            if self.armed and self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND:
                self.landed_since = None
            return mav.MAV_RESULT_ACCEPTED
        if main == MAIN_AUTO and sub == SUB_AUTO_LOITER:
            self._hold_here()
            return mav.MAV_RESULT_ACCEPTED
        if main == MAIN_AUTO and sub == SUB_AUTO_LAND:
            self.main_mode, self.sub_mode = MAIN_AUTO, SUB_AUTO_LAND
            return mav.MAV_RESULT_ACCEPTED
        if main in (MAIN_POSCTL, MAIN_MANUAL):
            self.main_mode, self.sub_mode = main, 0
            self.hold_pos = self.pos.copy()
            return mav.MAV_RESULT_ACCEPTED
        return mav.MAV_RESULT_UNSUPPORTED

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        name = _MSG_NAME_BY_ID.get(msg_id)
        if name is None:
            return mav.MAV_RESULT_UNSUPPORTED
        if interval_us < 0:  # -1 disables the stream
            self.intervals.pop(name, None)
        elif interval_us == 0:  # 0 restores the default
            hz = DEFAULT_RATES.get(name, 0.0)
            if hz > 0:
                self.intervals[name] = 1.0 / hz
        else:
            self.intervals[name] = interval_us * 1e-6
        self.next_send.setdefault(name, 0.0)
        return mav.MAV_RESULT_ACCEPTED

    def _setpoint(self, msg: mav.MAVLink_message, now: float) -> None:
        if msg.coordinate_frame != mav.MAV_FRAME_LOCAL_NED:
            return
        if (msg.type_mask & _VEL_ONLY_MASK_BITS) != _VEL_ONLY_MASK_BITS:
            return  # only velocity setpoints are simulated
        v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        if not np.all(np.isfinite(v)):
            self.nonfinite_setpoints += 1
            return  # PX4 ignores a non-finite setpoint; the stream then counts as lost
        self.last_setpoint = now
        self.v_cmd_offboard = v

    # ---- dynamics -------------------------------------------------------------------------------
    def step(self, now: float, dt: float) -> None:
        """Advance PX4's mode rules and the lagged velocity dynamics by dt seconds."""
        if self.cfg.drive_velocity is not None:  # a rover: constant velocity on the ground
            self.vel = np.array([*self.cfg.drive_velocity, 0.0], dtype=float)
            self.pos = self.pos + self.vel * dt
            return
        if self.in_offboard and not self._setpoints_streaming(now):
            self._hold_here()  # PX4's offboard-loss failsafe: hold position
            self.offboard_exits += 1
        target = self._velocity_target(now)
        airborne = self.landed_state != mav.MAV_LANDED_STATE_ON_GROUND
        if airborne:
            target = target + np.array([0.0, 0.0, self.cfg.sink_rate])
            self.horizontal.command([[target[1], target[0]]])
            self.horizontal.advance(dt)
        if airborne or target[2] < 0.0:  # on the ground only a climb moves it (no wander through the floor)
            self.vertical.command([[target[2]]])
            self.vertical.advance(dt)
        self._sync()
        self._ground_contact(now)

    def place(self, ned: Sequence[float]) -> None:
        """Put the vehicle at a NED position (true), at rest."""
        n, e, d = (float(v) for v in ned)
        self.horizontal.x[0] = (e, n)
        self.vertical.x[0] = (d,)
        self._sync()

    def _sync(self) -> None:
        """pos, vel (NED, true) from the dynamics."""
        (e, n), (d,) = self.horizontal.x[0], self.vertical.x[0]
        (ve, vn), (vd,) = self.horizontal.true_velocity[0], self.vertical.true_velocity[0]
        self.pos = np.array([n, e, d])
        self.vel = np.array([vn, ve, vd])

    def _on_ground(self) -> None:
        """Touching the ground: no way down, and at rest horizontally."""
        self.vertical.x[0, 0] = 0.0
        self.vertical.response.v_f[:] = np.minimum(self.vertical.response.v_f, 0.0)
        self.vertical.response.v_s[:] = np.minimum(self.vertical.response.v_s, 0.0)
        self._sync()

    def reported(self) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) NED as the autopilot reports them (its estimates, with noise)."""
        p_h, v_h = self.horizontal.sample_telemetry()
        p_v, v_v = self.vertical.sample_telemetry()
        noise = self.rng.standard_normal(2) * self.cfg.position_noise if self.cfg.position_noise > 0 else 0.0
        p = np.array([p_h[0, 1], p_h[0, 0], p_v[0, 0]])
        p[:2] += noise
        if self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND:
            p[2], v_v = min(p[2], 0.0), np.zeros((1, 1))
        return p, np.array([v_h[0, 1], v_h[0, 0], v_v[0, 0]])

    def _velocity_target(self, now: float) -> np.ndarray:
        if not self.armed:
            return np.zeros(3)
        if self.in_offboard:
            v = getattr(self, "v_cmd_offboard", np.zeros(3)).copy()
        elif self.sub_mode == SUB_AUTO_TAKEOFF and self.main_mode == MAIN_AUTO:
            v = self._goto(np.array([self.hold_pos[0], self.hold_pos[1], -self.takeoff_target]))
            if abs(self.pos[2] + self.takeoff_target) < 0.2:
                self._hold_here()
                self.landed_state = mav.MAV_LANDED_STATE_IN_AIR
        elif self.sub_mode == SUB_AUTO_LAND and self.main_mode == MAIN_AUTO:
            v = np.array([0.0, 0.0, self.cfg.land_speed])
            if self.landed_state == mav.MAV_LANDED_STATE_IN_AIR:
                self.landed_state = mav.MAV_LANDED_STATE_LANDING
        else:
            v = self._goto(self.hold_pos)  # hold / position mode
        horiz = np.linalg.norm(v[:2])
        if horiz > self.cfg.max_speed:
            v[:2] *= self.cfg.max_speed / horiz
        v[2] = float(np.clip(v[2], -self.cfg.max_climb, self.cfg.max_climb))
        return v

    def _goto(self, point: np.ndarray) -> np.ndarray:
        # PX4's position loop: proportional, MPC_XY_P = 0.95, MPC_Z_P = 1.0 (the px4-sih parameters)
        return np.array([0.95, 0.95, 1.0]) * (point - self.pos)

    def _ground_contact(self, now: float) -> None:
        if self.pos[2] >= 0.0:  # down is positive: at or below the ground
            self._on_ground()
            if self.landed_state in (mav.MAV_LANDED_STATE_LANDING, mav.MAV_LANDED_STATE_IN_AIR):
                self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
                for dyn in (self.horizontal, self.vertical):
                    dyn.response.v_f[:] = 0.0
                    dyn.response.v_s[:] = 0.0
                    dyn.command(np.zeros_like(dyn.x))
                self._sync()
                self.vel[:] = 0.0
                self.landed_since = now
                self._hold_here()
            if self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND and self.armed and self.landed_since is not None \
                    and now - self.landed_since > 1.0 and not self.in_offboard:
                self.armed = False  # PX4 auto-disarms shortly after touchdown (COM_DISARM_LAND)
        elif self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND and self.pos[2] < -0.3:
            self.landed_state = mav.MAV_LANDED_STATE_IN_AIR  # lifted off in offboard
            self.landed_since = None

    # ---- telemetry -------------------------------------------------------------------------------
    def geodetic(self, ned: Optional[np.ndarray] = None) -> tuple[float, float, float]:
        """Geodetic coordinates of a NED point (default: the true position)."""
        p = self.pos if ned is None else ned
        return ned_to_geodetic(self.cfg.home, float(p[0]), float(p[1]), float(p[2]))

    def _build(self, name: str, now: float) -> mav.MAVLink_message:
        t_ms = int((now - self.t0) * 1000) & 0xFFFFFFFF
        if name == "HEARTBEAT":
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            status = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
            return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base,
                                                 self.custom_mode, status, 3)
        if name == "SYS_STATUS":
            health = _SENSORS | mav.MAV_SYS_STATUS_PREARM_CHECK if self.cfg.healthy else \
                _SENSORS & ~mav.MAV_SYS_STATUS_SENSOR_GPS
            present = _SENSORS | mav.MAV_SYS_STATUS_PREARM_CHECK
            return mav.MAVLink_sys_status_message(present, present, health, 200, 16000, 500, 90,
                                                  0, 0, 0, 0, 0, 0, 0, 0, 0)
        if name == "GPS_RAW_INT":
            lat, lon, alt = self.geodetic(self._telemetry(now)[0])
            fix = 3 if self.cfg.healthy else 0
            return mav.MAVLink_gps_raw_int_message(int((now - self.t0) * 1e6), fix, int(lat * 1e7), int(lon * 1e7),
                                                   int(alt * 1000), 80, 120, 0, 65535, 12)
        if name == "HOME_POSITION":
            lat0, lon0, alt0 = self.cfg.home
            return mav.MAVLink_home_position_message(int(lat0 * 1e7), int(lon0 * 1e7), int(alt0 * 1000),
                                                     0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if name == "EXTENDED_SYS_STATE":
            return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, self.landed_state)
        if name == "ATTITUDE":
            return mav.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        if name == "LOCAL_POSITION_NED":
            p, v = self._telemetry(now)
            return mav.MAVLink_local_position_ned_message(t_ms, p[0], p[1], p[2], v[0], v[1], v[2])
        if name == "GLOBAL_POSITION_INT":
            p, v = self._telemetry(now)
            lat, lon, alt = self.geodetic(p)
            v = v * 100.0
            return mav.MAVLink_global_position_int_message(t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                           int(alt * 1000), int(-p[2] * 1000),
                                                           int(v[0]), int(v[1]), int(v[2]), 0)
        if name == "AUTOPILOT_VERSION":
            caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
            return mav.MAVLink_autopilot_version_message(caps, 0x010E0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                         0, 0, self.cfg.system_id, [0] * 18)
        raise KeyError(name)

    def _telemetry(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """One reported (position, velocity) per instant, shared by the messages sent then
        (LOCAL_POSITION_NED and GLOBAL_POSITION_INT of one estimate agree, as PX4's do)."""
        if getattr(self, "_tel_at", None) != now:
            if self.cfg.drive_velocity is not None:
                self._tel = (self.pos.copy(), self.vel.copy())
            else:
                self._tel = self.reported()
            self._tel_at = now
        return self._tel

    def send_due(self, now: float) -> None:
        """Send every stream whose interval has elapsed, and the delayed ACKs now due."""
        while self.pending_acks and self.pending_acks[0][0] <= now:
            self._send(self.pending_acks.pop(0)[1])
        for name, interval in list(self.intervals.items()):
            if now >= self.next_send.get(name, 0.0):
                self.next_send[name] = max(self.next_send.get(name, 0.0) + interval, now)
                self._send(self._build(name, now))


# WGS 84
_A = 6378137.0
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)
_B = _A * math.sqrt(1.0 - _E2)


def ned_to_geodetic(home: tuple[float, float, float], north: float, east: float, down: float
                    ) -> tuple[float, float, float]:
    """(lat °, lon °, alt m) of a point north/east/down metres from `home` on WGS 84: the
    NED offset rotated into ECEF, then Heikkinen's closed-form ECEF → geodetic (exact, as
    pymap3d.ned2geodetic, in scalar arithmetic: a vehicle sends a position 50 times a second)."""
    lat0, lon0 = math.radians(home[0]), math.radians(home[1])
    sp, cp, sl, cl = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
    n0 = _A / math.sqrt(1.0 - _E2 * sp * sp)
    x = (n0 + home[2]) * cp * cl - sp * cl * north - sl * east - cp * cl * down
    y = (n0 + home[2]) * cp * sl - sp * sl * north + cl * east - cp * sl * down
    z = (n0 * (1.0 - _E2) + home[2]) * sp + cp * north - sp * down
    a2, b2 = _A * _A, _B * _B
    p2 = x * x + y * y
    p = math.sqrt(p2)
    f = 54.0 * b2 * z * z
    g = p2 + (1.0 - _E2) * z * z - _E2 * (a2 - b2)
    c = _E2 * _E2 * f * p2 / (g * g * g)
    s = (1.0 + c + math.sqrt(c * c + 2.0 * c)) ** (1.0 / 3.0)
    k = s + 1.0 + 1.0 / s
    pp = f / (3.0 * k * k * g * g)
    q = math.sqrt(1.0 + 2.0 * _E2 * _E2 * pp)
    r0 = -pp * _E2 * p / (1.0 + q) + math.sqrt(max(0.5 * a2 * (1.0 + 1.0 / q) - pp * (1.0 - _E2) * z * z / (q * (1.0 + q))
                                                   - 0.5 * pp * p2, 0.0))
    u = math.sqrt((p - _E2 * r0) ** 2 + z * z)
    v = math.sqrt((p - _E2 * r0) ** 2 + (1.0 - _E2) * z * z)
    z0 = b2 * z / (_A * v)
    lat = math.atan2(z + (a2 - b2) / b2 * z0, p)
    return math.degrees(lat), math.degrees(math.atan2(y, x)), u * (1.0 - b2 / (_A * v))


class SimFleet:
    """Many `SimVehicle`s stepped by one background thread (a context manager).

    tick: physics and polling period in seconds; incoming datagrams wake the thread at
    once, so a setpoint is applied without waiting for the next tick.  clock: real time
    (default), or a `flight.clock.LockstepClock` shared with the runtime of the same
    process, which then decides when the vehicles step (see that module).
    """

    def __init__(self, configs: Iterable[VehicleConfig], tick: float = 0.01, clock: Optional[Clock] = None):
        self.clock = clock if clock is not None else RealClock()
        self.vehicles = [SimVehicle(c, self.clock) for c in configs]
        ids = [v.cfg.system_id for v in self.vehicles]
        ports = [v.cfg.port for v in self.vehicles]
        if len(set(ports)) != len(ports):
            raise ValueError(f"ports {ports}: every vehicle needs its own port")
        if len(set(ids)) != len(ids):
            raise ValueError(f"system ids {ids}: every vehicle needs its own MAVLink system id")
        self.tick = tick
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._selector = selectors.DefaultSelector()
        for v in self.vehicles:
            self._selector.register(v.sock, selectors.EVENT_READ, v)

    def __getitem__(self, i: int) -> SimVehicle:
        return self.vehicles[i]

    def __len__(self) -> int:
        return len(self.vehicles)

    def start(self) -> "SimFleet":
        self.clock.fleet_start()
        self._thread = threading.Thread(target=self._run, name="formsafe-sim-vehicles", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._selector.close()
        for v in self.vehicles:
            v.close()

    def __enter__(self) -> "SimFleet":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        clock = self.clock
        while not self._stop.is_set():
            for key, _ in self._selector.select(timeout=clock.poll_timeout(self.tick)):
                with key.data.lock:
                    key.data.poll(clock.now())
            step = clock.fleet_step(self.tick, self.vehicles)
            if step is None:
                if clock.lockstep_active:
                    for v in self.vehicles:
                        with v.lock:
                            v.keep_alive()
                continue
            now, dt = step
            for v in self.vehicles:
                with v.lock:
                    v.step(now, dt)
                    v.send_due(now)
            clock.fleet_done(now)


def fleet_configs(n: int, base_port: int, homes: Optional[Sequence[tuple[float, float, float]]] = None,
                  **overrides: object) -> list[VehicleConfig]:
    """N vehicle configurations on ports base_port .. base_port+N−1 with system ids 1..N,
    like N PX4 SITL instances; homes: one (lat, lon, alt) per vehicle, or one for all."""
    if n < 1:
        raise ValueError(f"n = {n}: need at least one vehicle")
    if homes is None:
        homes = [VehicleConfig.__dataclass_fields__["home"].default] * n
    elif len(homes) == 1:
        homes = list(homes) * n
    elif len(homes) != n:
        raise ValueError(f"homes: got {len(homes)} homes for {n} vehicles (give one, or one per vehicle)")
    seed = overrides.pop("seed", None)
    seed = 0 if seed is None else int(seed)
    # every vehicle its own random stream: one seed would give the whole fleet one wander
    return [VehicleConfig(port=base_port + k, system_id=k + 1, home=tuple(homes[k]),  # type: ignore[arg-type]
                          seed=seed * 1000 + k, **overrides) for k in range(n)]
