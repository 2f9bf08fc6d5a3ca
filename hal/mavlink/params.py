"""The MAVLink backend's and its emulated vehicle's parameters, as named in a mission's `backend.params`.

Kept apart from the backend and the emulated vehicle so that a mission can be read and checked, and
the backend configured for a real link, without loading the emulator or the simulator under it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hal.mavlink import autopilot as ap
from hal.mavlink.autopilot import rules_for
from hal.simparams import SimParams

ANGLE_BOOST_CHOICES = ("compensate", "disable")

MAV_COMP_ID_ONBOARD_COMPUTER = 191


@dataclass(frozen=True)
class VehicleSimParams:
    """The emulated vehicle: its world (SimParams), autopilot timings and gains, link faults."""

    sim: SimParams = field(default_factory=SimParams)
    hover_thrust_ratio: float | None = None  # the true normalised thrust at hover; None: m g / max_thrust_n
    hover_param: float | None = None  # MPC_THR_HOVER / MOT_THST_HOVER as set on the vehicle; None: the true ratio
    angle_boost: int = 1  # ArduPilot ATC_ANGLE_BOOST as set on the vehicle (its default: 1, boost on)
    land_detect_s: float = 1.0  # [assumption] on the ground this long before the land detector says landed
    system_id: int = 1
    component_id: int = 1
    heartbeat_rate_hz: float = 1.0
    attitude_rate_hz: float = 20.0  # [assumption] streams before SET_MESSAGE_INTERVAL asks otherwise
    imu_rate_hz: float = 50.0
    status_rate_hz: float = 2.0
    pressure_rate_hz: float = 2.0  # [assumption] ArduPilot's SCALED_PRESSURE before SET_MESSAGE_INTERVAL
    px4_offboard_signal_s: float = 1.0  # "only after receiving the signal for more than a second"
    px4_offboard_loss_s: float = 1.0  # COM_OF_LOSS_T [assumption: its default]
    ardupilot_attitude_timeout_s: float = 1.0  # GUIDED_ATTITUDE_TIMEOUT_MS 1000
    ardupilot_gcs_timeout_s: float = 5.0  # FS_GCS_TIMEOUT [assumption: its default]
    guid_options: int = ap.GUID_OPTION_THRUST_AS_THRUST  # ArduPilot GUID_OPTIONS as set on the vehicle
    wpnav_speed_up_m_s: float = 2.5  # WPNAV_SPEED_UP [assumption: default 250 cm/s]
    wpnav_speed_dn_m_s: float = 1.5  # WPNAV_SPEED_DN [assumption: default 150 cm/s]
    land_speed_m_s: float = 0.5  # failsafe landing descent [assumption]
    climb_gain_s_m: float = 1.0  # [assumption] vertical-speed loop: thrust change (of hover) per m/s of error
    yaw_gain_per_s: float = 2.8  # [assumption] yaw attitude loop P gain (rad/s per rad of error)
    auto_disarm_s: float = 2.0  # [assumption] on the ground this long after a landing: motors off
    corrupt_probability: float = 0.0  # per sent frame: flip one bit
    drop_probability: float = 0.0  # per sent frame: never sent

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        self.sim.validate()
        for name in ("heartbeat_rate_hz", "attitude_rate_hz", "imu_rate_hz", "status_rate_hz", "pressure_rate_hz",
                     "px4_offboard_signal_s", "px4_offboard_loss_s", "ardupilot_attitude_timeout_s",
                     "ardupilot_gcs_timeout_s", "wpnav_speed_up_m_s", "wpnav_speed_dn_m_s", "land_speed_m_s",
                     "climb_gain_s_m", "yaw_gain_per_s", "auto_disarm_s", "land_detect_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("hover_thrust_ratio", "hover_param"):
            value = getattr(self, name)
            if value is not None and not 0.0 < value < 1.0:
                raise ValueError(f"{name}: must be in (0, 1), got {value}")
        if self.angle_boost not in (0, 1):
            raise ValueError(f"angle_boost: ATC_ANGLE_BOOST is 0 or 1, got {self.angle_boost}")
        for name in ("corrupt_probability", "drop_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must be in [0, 1], got {getattr(self, name)}")
        for name in ("system_id", "component_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name}: must be 1..255, got {getattr(self, name)}")


@dataclass(frozen=True)
class MavlinkParams:
    """Backend parameters, as named in a mission's `backend.params`."""

    url: str = "sim"  # "sim": the in-process emulated vehicle on 127.0.0.1 (lockstep); else a link URL
    autopilot: str = "px4"  # "px4" (OFFBOARD) or "ardupilot" (Copter GUIDED_NOGPS)
    hover_thrust_ratio: float | None = None  # normalised thrust at hover; None: the vehicle's own parameter
    # (MPC_THR_HOVER / MOT_THST_HOVER, read at connect), else m g / max_thrust_n (thrust 1.0 = max_thrust_n)
    hover_estimate_bound: float = 0.15  # the online hover estimate stays within this fraction of it; 0: off
    hover_estimate_tau_s: float = 5.0  # time constant of the online hover estimate
    # ArduPilot's ATC_ANGLE_BOOST: "compensate" reads it and, while it is 1, sends the thrust without our
    # tilt compensation; "disable" sets it to 0 and verifies. Unknown or not set: arming is refused.
    angle_boost: str = "compensate"
    send_vision_pose: bool = False  # forward the estimator's pose as VISION_POSITION_ESTIMATE (send_vision_pose)
    system_id: int = 1  # ours: a companion computer shares the vehicle's system id...
    component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER  # ...with its own component id
    target_system: int = 1
    target_component: int = 1  # MAV_COMP_ID_AUTOPILOT1
    setpoint_rate_hz: float = 20.0  # keep-alive of the newest command (PX4 needs > 2 Hz, ArduPilot < 1 s gaps)
    heartbeat_rate_hz: float = 1.0
    imu_rate_hz: float = 200.0  # requested with MAV_CMD_SET_MESSAGE_INTERVAL (the sim's IMU rate)
    attitude_rate_hz: float = 50.0
    status_rate_hz: float = 5.0
    baro_rate_hz: float = 20.0  # ArduPilot: SCALED_PRESSURE (PX4's pressure altitude rides in HIGHRES_IMU)
    service_rate_hz: float = 100.0  # the I/O loop; the lockstep step
    link_timeout_s: float = 0.3  # no valid message for this long: link lost
    heartbeat_timeout_s: float = 3.0  # no HEARTBEAT for this long: link lost
    connect_timeout_s: float = 5.0  # the first HEARTBEAT must arrive within this
    ack_timeout_s: float = 0.5
    command_retries: int = 3
    state_timeout_s: float = 2.0  # the HEARTBEAT must confirm a mode or arming change within this
    disarm_timeout_s: float = 4.0  # a plain disarm is retried this long while the landed check refuses it
    offboard_warmup_s: float = 1.2  # PX4: stream setpoints this long before asking for OFFBOARD (> 1 s)
    command_hold_s: float = 1.0  # armed, a command not renewed for this long is no longer repeated
    max_yaw_lead_rad: float = 0.5  # the integrated yaw setpoint stays this close to the reported yaw
    set_thrust_option: bool = True  # ArduPilot: set GUID_OPTIONS bit 3 when it is missing (else refuse to arm)
    realtime: bool = False  # sim only: pace the lockstep to the wall clock
    emulator: VehicleSimParams = field(default_factory=VehicleSimParams)  # url 'sim' only: the emulated vehicle

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        rules_for(self.autopilot)
        if not self.url:
            raise ValueError("url: give a MAVLink URL (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, a serial "
                             "device) or 'sim'")
        if self.hover_thrust_ratio is not None and not 0.0 < self.hover_thrust_ratio < 1.0:
            raise ValueError(f"hover_thrust_ratio: must be in (0, 1), got {self.hover_thrust_ratio}")
        if not 0.0 <= self.hover_estimate_bound < 1.0:
            raise ValueError(f"hover_estimate_bound: must be in [0, 1), got {self.hover_estimate_bound}")
        if self.angle_boost not in ANGLE_BOOST_CHOICES:
            raise ValueError(f"angle_boost: must be one of {', '.join(ANGLE_BOOST_CHOICES)}, got {self.angle_boost!r}")
        for name in ("setpoint_rate_hz", "heartbeat_rate_hz", "imu_rate_hz", "attitude_rate_hz", "status_rate_hz",
                     "baro_rate_hz", "service_rate_hz", "link_timeout_s", "heartbeat_timeout_s", "connect_timeout_s",
                     "ack_timeout_s", "state_timeout_s", "disarm_timeout_s", "offboard_warmup_s", "command_hold_s",
                     "max_yaw_lead_rad", "hover_estimate_tau_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if self.command_retries < 0:
            raise ValueError(f"command_retries: must be >= 0, got {self.command_retries}")
        if self.setpoint_rate_hz <= 2.0:
            raise ValueError(f"setpoint_rate_hz: PX4 leaves OFFBOARD below 2 Hz; stream faster, got "
                             f"{self.setpoint_rate_hz}")
        if self.autopilot == "px4" and self.offboard_warmup_s <= 1.0:
            raise ValueError(f"offboard_warmup_s: PX4 needs the stream for more than 1 s, got {self.offboard_warmup_s}")
        slowest = 1.0 / min(self.imu_rate_hz, self.attitude_rate_hz)
        if not max(2.0 * slowest, 2.0 / self.service_rate_hz) < self.link_timeout_s <= 0.5:
            raise ValueError(f"link_timeout_s: must exceed two periods of the fastest streams and be at most 0.5 s, "
                             f"got {self.link_timeout_s}")
        if self.heartbeat_timeout_s <= 1.0 / self.heartbeat_rate_hz:
            raise ValueError("heartbeat_timeout_s: must exceed the heartbeat period")
        for name in ("system_id", "component_id", "target_system", "target_component"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name}: must be 1..255, got {getattr(self, name)}")
        self.emulator.validate()
