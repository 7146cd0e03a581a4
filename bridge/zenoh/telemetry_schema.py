"""quadsil's Zenoh telemetry schema: topics, version, payloads (docs/telemetry.md).

Every message is a JSON object on ``quadsil/<vehicle>/<topic>`` with ``"schema"``
(:data:`SCHEMA_VERSION`), ``"t"`` (simulated seconds) and the topic's fields. World frame ENU
(x east, y north, z up), body frame FLU, quaternions (w, x, y, z) rotating body vectors into the
world, ZYX Euler angles, SI units; names carry the frame and unit (docs/telemetry.md).

Versioning: ``quadsil.telemetry/<major>``. Adding a field keeps the major number (readers
ignore fields they do not know); removing or renaming a field, or changing its unit, frame or
meaning, increments it. :func:`check_schema` accepts any message of the same major version.

Payloads are dataclasses; :func:`to_message` turns one into the JSON object (arrays become
lists of floats, non-finite floats become ``null``, enums their lower-case names). A field
that is ``None`` is "not known from this source" (e.g. truth or d with PX4) and is left out.
The builders (``*_from_*``) take the simulator's and the autopilot's own objects; they do the
frame conversions through :mod:`quadsil.bridge.frames` only.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadsil.bridge import frames

SCHEMA_FAMILY = "quadsil.telemetry"
SCHEMA_MAJOR = 1
SCHEMA_VERSION = f"{SCHEMA_FAMILY}/{SCHEMA_MAJOR}"
KEY_PREFIX = "quadsil"


class Topic(enum.Enum):
    """Telemetry topics (the last chunk of ``quadsil/<vehicle>/<topic>``)."""

    TRUTH = "truth"
    STATE = "state"
    STATUS = "status"
    REFERENCE = "reference"
    SETPOINT = "setpoint"
    TRACKING = "tracking"
    ACTUATORS = "actuators"
    EVENTS = "events"


#: Default publication rates in Hz of simulated time (events: every event, no limit).
DEFAULT_RATES_HZ: dict[Topic, float] = {
    Topic.TRUTH: 50.0,
    Topic.STATE: 50.0,
    Topic.STATUS: 10.0,
    Topic.REFERENCE: 50.0,
    Topic.SETPOINT: 50.0,
    Topic.TRACKING: 50.0,
    Topic.ACTUATORS: 50.0,
}
#: Topics sent with congestion control DROP (a slow subscriber loses samples, the
#: simulation never waits); the others use BLOCK (status and events are rare and matter).
HIGH_RATE_TOPICS = frozenset(
    {Topic.TRUTH, Topic.STATE, Topic.REFERENCE, Topic.SETPOINT, Topic.TRACKING, Topic.ACTUATORS}
)


def vehicle_name(instance: int) -> str:
    """The vehicle key chunk of instance i: ``v<i>``."""
    return f"v{int(instance)}"


def topic_key(vehicle: str, topic: Topic | str) -> str:
    """``quadsil/<vehicle>/<topic>``."""
    name = topic.value if isinstance(topic, Topic) else str(topic)
    return f"{KEY_PREFIX}/{vehicle}/{name}"


def split_key(key: str) -> tuple[str, str] | None:
    """(vehicle, topic) of a ``quadsil/<vehicle>/<topic...>`` key; None for other keys."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != KEY_PREFIX or not parts[1]:
        return None
    return parts[1], "/".join(parts[2:])


# --------------------------------------------------------------------------- payloads
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class Severity(enum.Enum):
    DEBUG = "debug"
    INFO = "info"
    WARNING = "warning"
    ERROR = "error"


@dataclass
class Truth:
    """Ground truth from the simulated airframe (not published with PX4-only setups)."""

    pos_enu_m: Vec3
    vel_enu_m_s: Vec3
    acc_enu_m_s2: Vec3
    q_enu_flu: Quat
    euler_rad: Vec3  # roll, pitch, yaw (ZYX, FLU -> ENU)
    rate_flu_rad_s: Vec3
    rotor_speed_rad_s: tuple[float, ...] | None = None
    rotor_thrust_n: tuple[float, ...] | None = None
    contact: str | None = None  # ground contact state
    crash_reason: str | None = None


@dataclass
class State:
    """The autopilot's estimate (embedded EKF-like estimator or PX4's EKF2)."""

    pos_enu_m: Vec3
    vel_enu_m_s: Vec3
    q_enu_flu: Quat
    euler_rad: Vec3
    rate_flu_rad_s: Vec3
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_amsl_m: float | None = None
    alt_rel_m: float | None = None
    local_position_valid: bool | None = None
    global_position_valid: bool | None = None


@dataclass
class Status:
    armed: bool
    mode: str  # PX4 mode name (OFFBOARD, AUTO_LOITER, ...) or the custom mode number
    landed_state: str  # on_ground, in_air, takeoff, landing, undefined
    failsafe: bool
    battery_voltage_v: float | None = None
    battery_current_a: float | None = None
    battery_remaining: float | None = None  # fraction 0..1
    system_status: int | None = None  # MAV_STATE
    prearm_ok: bool | None = None
    sensors_healthy: bool | None = None
    gps_fix_type: int | None = None
    gps_satellites: int | None = None
    mission_seq: int | None = None
    mission_count: int | None = None


@dataclass
class ReferencePoint:
    """The reference the offboard node tracks at t (missions.references.ReferenceSample)."""

    pos_enu_m: Vec3
    vel_enu_m_s: Vec3
    acc_enu_m_s2: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float = 0.0
    yaw_acc_rad_s2: float = 0.0
    mission: str | None = None  # mission name, or "external"


@dataclass
class Setpoint:
    """What is commanded to the autopilot (offboard node) or inside it (autopilot)."""

    source: str  # "offboard" (SET_ATTITUDE_TARGET sent) or "autopilot" (its own cascade)
    q_enu_flu: Quat | None = None
    thrust: float | None = None  # normalised collective thrust 0..1
    thrust_n: float | None = None  # collective thrust, newtons
    rate_flu_rad_s: Vec3 | None = None
    torque_flu_n_m: Vec3 | None = None
    pos_enu_m: Vec3 | None = None
    vel_enu_m_s: Vec3 | None = None


@dataclass
class Tracking:
    """Tracking errors (reference minus measured) and disturbances.

    ``d`` is the true disturbance (known in simulation only), ``d_hat`` the observer's
    estimate, both in the controller's channels named by ``channels``.
    """

    pos_err_enu_m: Vec3
    vel_err_enu_m_s: Vec3 | None = None
    yaw_err_rad: float | None = None
    euler_err_rad: Vec3 | None = None
    d: tuple[float, ...] | None = None
    d_hat: tuple[float, ...] | None = None
    channels: tuple[str, ...] | None = None


@dataclass
class Actuators:
    motors: tuple[float, ...]  # commands 0..1, motors 1..4 in PX4 quad-X order
    armed: bool | None = None


@dataclass
class Event:
    kind: str  # e.g. "armed", "mode", "mission", "failsafe", "statustext"
    text: str = ""
    severity: Severity = Severity.INFO
    data: dict | None = None


PAYLOAD_TYPES: dict[Topic, type] = {
    Topic.TRUTH: Truth,
    Topic.STATE: State,
    Topic.STATUS: Status,
    Topic.REFERENCE: ReferencePoint,
    Topic.SETPOINT: Setpoint,
    Topic.TRACKING: Tracking,
    Topic.ACTUATORS: Actuators,
    Topic.EVENTS: Event,
}


# --------------------------------------------------------------------------- JSON
_isfinite = math.isfinite


def to_plain(v: Any) -> Any:
    """A JSON-ready copy of v: lists of floats, None for non-finite floats, enum names."""
    t = type(v)  # fast paths first: most of a payload is floats and tuples of floats
    if t is float:
        return v if _isfinite(v) else None
    if t is tuple or t is list:
        return [x if type(x) is float and _isfinite(x) else to_plain(x) for x in v]
    if v is None or isinstance(v, (bool, str, int)):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, enum.Enum):
        return v.value if isinstance(v.value, str) else v.name.lower()
    if isinstance(v, np.ndarray):
        return [to_plain(float(x)) for x in v.ravel()]
    if isinstance(v, np.generic):
        return to_plain(v.item())
    if isinstance(v, Mapping):
        return {str(k): to_plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [to_plain(x) for x in v]
    if dataclasses.is_dataclass(v):
        return payload_dict(v)
    raise TypeError(f"cannot put {type(v).__name__} in a telemetry message")


_FIELDS: dict[type, tuple[str, ...]] = {}


def payload_dict(payload: Any) -> dict:
    """The JSON-ready dict of a payload dataclass (None fields left out) or mapping."""
    if isinstance(payload, Mapping):
        return {str(k): to_plain(v) for k, v in payload.items() if v is not None}
    cls = type(payload)
    names = _FIELDS.get(cls)
    if names is None:
        names = _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(payload))
    out = {}
    for name in names:
        v = getattr(payload, name)
        if v is not None:
            out[name] = to_plain(v)
    return out


def to_message(t: float, payload: Any) -> dict:
    """The message object: schema, t, then the payload's fields."""
    msg = {"schema": SCHEMA_VERSION, "t": to_plain(float(t))}
    msg.update(payload_dict(payload))
    return msg


def encode(msg: dict) -> bytes:
    """Strict JSON (no NaN tokens), compact."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


class SchemaError(ValueError):
    """A message is not a quadsil telemetry message of a version this code reads."""


def check_schema(msg: Any) -> dict:
    """``msg`` if it is a dict of a readable schema version (same major), else SchemaError."""
    if not isinstance(msg, dict):
        raise SchemaError("message is not a JSON object")
    schema = msg.get("schema")
    if not isinstance(schema, str) or "/" not in schema:
        raise SchemaError(f"message has no schema version (got {schema!r})")
    family, _, major = schema.partition("/")
    if family != SCHEMA_FAMILY or major.split(".")[0] != str(SCHEMA_MAJOR):
        raise SchemaError(f"unsupported schema {schema!r} (this code reads {SCHEMA_VERSION})")
    return msg


def decode(data: bytes | str) -> dict:
    """Parse and check one message (SchemaError / ValueError on bad input)."""
    try:
        msg = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SchemaError(f"malformed JSON: {exc}") from None
    return check_schema(msg)


# --------------------------------------------------------------------------- builders
def _vec(v) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def _quat(q) -> Quat:
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _name(v) -> str | None:
    if v is None:
        return None
    return v.name.lower() if isinstance(v, enum.Enum) else str(v)


def truth_from_vehicle(truth) -> Truth:
    """From ``quadsil.vehicle.flight_vehicle.TruthState`` (already ENU/FLU)."""
    q = np.asarray(truth.q_enu_flu, dtype=float)
    return Truth(
        pos_enu_m=_vec(truth.pos_enu_m),
        vel_enu_m_s=_vec(truth.vel_enu_m_s),
        acc_enu_m_s2=_vec(truth.accel_enu_m_s2),
        q_enu_flu=_quat(q),
        euler_rad=_vec(frames.euler_zyx_from_quat(q)),
        rate_flu_rad_s=_vec(truth.rate_flu_rad_s),
        rotor_speed_rad_s=tuple(float(x) for x in truth.rotor_speed_rad_s),
        rotor_thrust_n=tuple(float(x) for x in truth.thrust_n),
        contact=_name(truth.contact),
        crash_reason=_name(truth.crash_reason),
    )


def state_from_snapshot(snap) -> State:
    """From the autopilot's ``core_api.Snapshot`` (NED/FRD) to ENU/FLU."""
    q = frames.quat_ned_frd_to_enu_flu(np.asarray(snap.q_ned_frd, dtype=float))
    return State(
        pos_enu_m=_vec(frames.ned_to_enu(np.asarray(snap.pos_ned_m, dtype=float))),
        vel_enu_m_s=_vec(frames.ned_to_enu(np.asarray(snap.vel_ned_m_s, dtype=float))),
        q_enu_flu=_quat(q),
        euler_rad=_vec(frames.euler_zyx_from_quat(q)),
        rate_flu_rad_s=_vec(frames.frd_to_flu(np.asarray(snap.rate_frd_rad_s, dtype=float))),
        lat_deg=float(snap.lat_deg),
        lon_deg=float(snap.lon_deg),
        alt_amsl_m=float(snap.alt_amsl_m),
        alt_rel_m=float(snap.alt_rel_m),
        local_position_valid=bool(snap.local_position_valid),
        global_position_valid=bool(snap.global_position_valid),
    )


def state_from_sample(sample) -> State:
    """From an ODOMETRY sample (bridge/offboard/odometry.py ``StateSample``: the paper state in
    ENU, ZYX Euler angles and their rates) to ENU/FLU; body rates from the Euler rates."""
    from quadsil.model import paper_model as pm

    x = sample.x12
    phi, theta = float(x[pm.S_PHI]), float(x[pm.S_THETA])
    return State(
        pos_enu_m=tuple(float(x[i]) for i in (pm.S_X, pm.S_Y, pm.S_Z)),
        vel_enu_m_s=tuple(float(x[i]) for i in (pm.S_XD, pm.S_YD, pm.S_ZD)),
        q_enu_flu=tuple(float(v) for v in sample.q_enu_flu),
        euler_rad=(phi, theta, float(x[pm.S_PSI])),
        rate_flu_rad_s=tuple(float(v) for v in frames.body_rates_from_euler_rates_zyx(
            phi, theta, x[pm.S_PHID], x[pm.S_THETAD], x[pm.S_PSID])),
    )


def mode_name(custom_mode: int) -> str:
    """PX4 custom mode name (``OFFBOARD``...), or the number when unknown."""
    from quadsil.bridge.mavlink.px4_enums import Px4Mode

    try:
        return Px4Mode(int(custom_mode)).name
    except ValueError:
        return str(int(custom_mode))


def status_from_snapshot(snap) -> Status:
    pct = int(snap.battery_remaining_pct)
    return Status(
        armed=bool(snap.armed),
        mode=mode_name(snap.custom_mode),
        landed_state=_name(snap.landed_state) or "undefined",
        failsafe=bool(snap.failsafe),
        battery_voltage_v=float(snap.battery_voltage_v),
        battery_current_a=float(snap.battery_current_a),
        battery_remaining=pct / 100.0 if 0 <= pct <= 100 else None,
        system_status=int(snap.system_status),
        prearm_ok=bool(snap.prearm_ok),
        sensors_healthy=bool(snap.sensors_healthy),
        gps_fix_type=int(snap.gps_fix_type),
        gps_satellites=int(snap.gps_satellites),
        mission_seq=int(snap.mission_seq),
        mission_count=int(snap.mission_count),
    )


def setpoint_from_snapshot(snap) -> Setpoint:
    """The autopilot's own setpoints (what its cascade tracks), ENU/FLU."""
    return Setpoint(
        source="autopilot",
        q_enu_flu=_quat(
            frames.quat_ned_frd_to_enu_flu(np.asarray(snap.q_setpoint_ned_frd, dtype=float))
        ),
        thrust=float(snap.thrust_setpoint),
        rate_flu_rad_s=_vec(
            frames.frd_to_flu(np.asarray(snap.rate_setpoint_frd_rad_s, dtype=float))
        ),
        pos_enu_m=_vec(frames.ned_to_enu(np.asarray(snap.pos_setpoint_ned_m, dtype=float))),
        vel_enu_m_s=_vec(frames.ned_to_enu(np.asarray(snap.vel_setpoint_ned_m_s, dtype=float))),
    )


def actuators_from_snapshot(snap) -> Actuators:
    return Actuators(motors=tuple(float(x) for x in snap.actuator_outputs), armed=bool(snap.armed))


def reference_from_sample(sample, mission: str | None = None) -> ReferencePoint:
    """From ``quadsil.missions.references.ReferenceSample``."""
    return ReferencePoint(
        pos_enu_m=_vec(sample.pos_enu_m),
        vel_enu_m_s=_vec(sample.vel_enu_m_s),
        acc_enu_m_s2=_vec(sample.acc_enu_m_s2),
        yaw_rad=float(sample.yaw_rad),
        yaw_rate_rad_s=float(sample.yaw_rate_rad_s),
        yaw_acc_rad_s2=float(sample.yaw_acc_rad_s2),
        mission=mission,
    )


def tracking_from(
    reference,
    pos_enu_m,
    vel_enu_m_s=None,
    yaw_rad: float | None = None,
    d=None,
    d_hat=None,
    channels=None,
) -> Tracking:
    """Errors reference minus measured from a ReferenceSample and the measured state."""
    ref_p = np.asarray(reference.pos_enu_m, dtype=float)
    err_v = None
    if vel_enu_m_s is not None:
        err_v = _vec(np.asarray(reference.vel_enu_m_s, dtype=float) - np.asarray(vel_enu_m_s))
    yaw_err = None
    if yaw_rad is not None:
        yaw_err = frames.wrap_pi(float(reference.yaw_rad) - float(yaw_rad))
    return Tracking(
        pos_err_enu_m=_vec(ref_p - np.asarray(pos_enu_m, dtype=float)),
        vel_err_enu_m_s=err_v,
        yaw_err_rad=yaw_err,
        d=None if d is None else tuple(float(x) for x in np.ravel(d)),
        d_hat=None if d_hat is None else tuple(float(x) for x in np.ravel(d_hat)),
        channels=None if channels is None else tuple(str(c) for c in channels),
    )
