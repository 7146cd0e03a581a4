"""PX4-named parameters of the embedded autopilot, with PX4's types and defaults.

PX4 has two parameter kinds: INT32 (MAV_PARAM_TYPE_INT32 = 6) and FLOAT (REAL32 = 9). On the
wire an INT32 value travels *bytewise*: its four bytes are copied into PARAM_VALUE's float
field (capability PARAM_ENCODE_BYTEWISE; PX4 mavlink_parameters.cpp). :func:`encode_wire` and
:func:`decode_wire` do that copy.

Defaults are PX4's own, from the module parameter files named next to each group
(PX4-Autopilot ``src/modules/<module>/*_params.yaml`` / ``*_params.c``, v1.14-v1.16 era); where
quadsil chooses a different value (SITL airframe settings) the comment says so. Index order is
alphabetical by name, as PX4's generated parameter table is, and stays stable for a given set
of definitions. Values that differ from the defaults are persisted per instance as JSON
(``params_<instance>.json``), written atomically.

The ``_HASH_CHECK`` pseudo-parameter (type UINT32 = 5) is a CRC32 over every parameter's name
and four value bytes in index order, like PX4's ``param_hash_check`` (mavlink_parameters.cpp);
QGroundControl compares it with its cache.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import json
import logging
import math
import os
import struct
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

HASH_CHECK_NAME = "_HASH_CHECK"


class ParamType(enum.IntEnum):
    """MAV_PARAM_TYPE values PX4 uses."""

    UINT32 = 5  # only for _HASH_CHECK
    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name (<= 16 chars), PX4 type, default, optional accepted range."""

    name: str
    type: ParamType
    default: float
    min: float | None = None
    max: float | None = None


def _f(name: str, default: float, lo: float | None = None, hi: float | None = None) -> ParamDef:
    return ParamDef(name, ParamType.REAL32, float(default), lo, hi)


def _i(name: str, default: int, lo: float | None = None, hi: float | None = None) -> ParamDef:
    return ParamDef(name, ParamType.INT32, int(default), lo, hi)


def default_definitions(instance: int) -> list[ParamDef]:
    """The parameter set of the embedded autopilot for vehicle ``instance``."""
    return [
        # commander_params.yaml
        _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0),
        _i("COM_OBL_RC_ACT", 0, 0, 7),
        _f("COM_DISARM_LAND", 2.0, -1.0, 20.0),
        _f("COM_DISARM_PRFLT", 10.0, -1.0, 30.0),
        _i("COM_ARM_WO_GPS", 1, 0, 2),
        _i("COM_ARMABLE", 1, 0, 1),  # 0: arming denied (armPermissionCheck)
        _i("COM_LOW_BAT_ACT", 0, 0, 3),  # 0 warning, 1 return, 2 land, 3 return then land
        _f("COM_FAIL_ACT_T", 5.0, 0.0, 25.0),
        _i("COM_RC_IN_MODE", 1, 0, 4),  # the value PX4 SITL reports
        _f("COM_DL_LOSS_T", 10.0, 5.0, 300.0),
        _i("NAV_DLL_ACT", 0, 0, 6),
        _i("NAV_RCL_ACT", 2, 0, 6),
        # navigator mission_params / navigator_params / rtl_params
        _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 100.0),
        _f("NAV_ACC_RAD", 10.0, 0.05, 200.0),
        _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0),
        _f("RTL_RETURN_ALT", 60.0, 0.0, 150.0),
        _f("RTL_DESCEND_ALT", 30.0, 2.0, 100.0),
        _f("RTL_LAND_DELAY", 0.0, -1.0, 300.0),
        # mc_pos_control: gains (multicopter_position_control_gain_params.yaml)
        _f("MPC_XY_P", 0.95, 0.0, 2.0),
        _f("MPC_Z_P", 1.0, 0.1, 1.5),
        _f("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0),
        _f("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0),
        _f("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0),
        _f("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0),
        _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0),
        _f("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0),
        # mc_pos_control: thrust, limits, takeoff/land, auto
        _f("MPC_THR_HOVER", 0.5, 0.1, 0.8),
        _f("MPC_THR_MIN", 0.12, 0.05, 1.0),
        _f("MPC_THR_MAX", 1.0, 0.0, 1.0),
        _f("MPC_LAND_SPEED", 0.7, 0.3, 10.0),
        _f("MPC_TKO_SPEED", 1.5, 1.0, 5.0),
        _f("MPC_XY_CRUISE", 5.0, 3.0, 20.0),
        _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0),
        _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0),
        _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0),
        _f("MPC_ACC_HOR", 3.0, 2.0, 15.0),
        _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0),
        _f("MPC_YAWRAUTO_MAX", 45.0, 0.0, 360.0),
        # mc_att_control_params
        _f("MC_ROLL_P", 6.5, 0.0, 12.0),
        _f("MC_PITCH_P", 6.5, 0.0, 12.0),
        _f("MC_YAW_P", 2.8, 0.0, 5.0),
        _f("MC_YAW_WEIGHT", 0.4, 0.0, 1.0),
        _f("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0),
        _f("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0),
        _f("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0),
        # mc_rate_control_params.yaml
        _f("MC_ROLLRATE_P", 0.15, 0.01, 0.5),
        _f("MC_ROLLRATE_I", 0.2, 0.0),
        _f("MC_ROLLRATE_D", 0.003, 0.0, 0.01),
        _f("MC_ROLLRATE_K", 1.0, 0.01, 5.0),
        _f("MC_PITCHRATE_P", 0.15, 0.01, 0.6),
        _f("MC_PITCHRATE_I", 0.2, 0.0),
        _f("MC_PITCHRATE_D", 0.003, 0.0),
        _f("MC_PITCHRATE_K", 1.0, 0.01, 5.0),
        _f("MC_YAWRATE_P", 0.2, 0.0, 0.6),
        _f("MC_YAWRATE_I", 0.1, 0.0),
        _f("MC_YAWRATE_D", 0.0, 0.0),
        _f("MC_YAWRATE_K", 1.0, 0.01, 5.0),
        _f("MC_RR_INT_LIM", 0.3, 0.0),
        _f("MC_PR_INT_LIM", 0.3, 0.0),
        _f("MC_YR_INT_LIM", 0.3, 0.0),
        # battery (lib/battery/module.yaml, commander)
        _f("BAT1_CAPACITY", -1.0, -1.0, 100000.0),
        _i("BAT1_N_CELLS", 3, 1, 16),  # PX4 SITL iris uses 3S (sim battery)
        _f("BAT1_V_CHARGED", 4.05, 0.0, 5.0),
        _f("BAT1_V_EMPTY", 3.6, 0.0, 5.0),
        _f("BAT_LOW_THR", 0.15, 0.12, 0.5),
        _f("BAT_CRIT_THR", 0.07, 0.05, 0.5),
        _f("BAT_EMERGEN_THR", 0.05, 0.03, 0.5),
        # simulation battery (simulation/battery_simulator)
        _f("SIM_BAT_DRAIN", 60.0, 1.0, 86400.0),
        _f("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0),
        # mavlink_params.yaml
        _i("MAV_SYS_ID", instance + 1, 1, 250),  # SITL startup sets instance + 1
        _i("MAV_COMP_ID", 1, 1, 250),
        _i("MAV_TYPE", 2, 0, 22),  # quad airframes set 2 (MAV_TYPE_QUADROTOR); module default 0
        _i("MAV_FWDEXTSP", 1, 0, 1),
        _i("MAV_HASH_CHK_EN", 1, 0, 1),
        # system
        _i("SYS_AUTOSTART", 10016, 0, 9999999),  # none_iris: SITL with an external simulator
        _i("SYS_HITL", 0, -1, 2),
        _i("IMU_INTEG_RATE", 250, 100, 1000),
        _i("EKF2_HGT_REF", 1, 0, 3),
        # quadsil's own (not in PX4): the estimator's kinematically consistent output
        # (estimator.py, SensorEstimator doc), 0 off (PX4's output), 1 on
        _i("QS_EKF_KIN_OUT", 0, 0, 1),
        _f("QS_EKF_KIN_TAUP", 0.05, 0.004, 10.0),  # s, its position time constant
        _f("QS_EKF_KIN_TAUV", 0.10, 0.004, 10.0),  # s, its velocity time constant
    ]


def encode_wire(ptype: ParamType, value: float) -> float:
    """The float that goes into PARAM_VALUE.param_value (INT32 copied bytewise)."""
    if ptype == ParamType.REAL32:
        return float(value)
    fmt = "<I" if ptype == ParamType.UINT32 else "<i"
    return struct.unpack("<f", struct.pack(fmt, int(value)))[0]


def decode_wire(wire_type: int, wire_value: float) -> float:
    """The number a PARAM_SET carries, given the type the client declared.

    Integer types (1..8) are bytewise; REAL32 is the float itself. Integer values whose bit
    pattern is a signalling NaN are not preserved by Python's float conversion (rare).
    """
    if wire_type in (ParamType.REAL32, 10):  # REAL32, REAL64
        return float(wire_value)
    raw = struct.pack("<f", wire_value)
    if wire_type in (1, 3, 5, 7):  # unsigned kinds: read as uint32
        return float(struct.unpack("<I", raw)[0])
    return float(struct.unpack("<i", raw)[0])


class ParamStore:
    """The autopilot's parameters: typed values by name and by index, persisted per instance."""

    def __init__(
        self,
        instance: int,
        directory: Path | None,
        definitions: list[ParamDef] | None = None,
    ) -> None:
        defs = definitions if definitions is not None else default_definitions(instance)
        self.instance = instance
        self._defs: dict[str, ParamDef] = {d.name: d for d in defs}
        self._names: list[str] = sorted(self._defs)
        self._index: dict[str, int] = {n: i for i, n in enumerate(self._names)}
        self._values: dict[str, float] = {n: self._defs[n].default for n in self._names}
        self._assigned: set[str] = set()  # set by PARAM_SET or loaded from the file
        self.path: Path | None = (
            Path(directory) / f"params_{instance}.json" if directory is not None else None
        )
        self._load()

    # ------------------------------------------------------------------ queries
    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: str) -> bool:
        return name in self._defs

    def names(self) -> list[str]:
        """All names in index order."""
        return list(self._names)

    def index_of(self, name: str) -> int:
        """Index of ``name`` (KeyError if unknown)."""
        return self._index[name]

    def name_at(self, index: int) -> str | None:
        """Name at ``index`` or None if out of range."""
        return self._names[index] if 0 <= index < len(self._names) else None

    def type_of(self, name: str) -> ParamType:
        return self._defs[name].type

    def get(self, name: str) -> float:
        """Current value (int-valued float for INT32); KeyError if unknown."""
        return self._values[name]

    def get_int(self, name: str) -> int:
        return int(self._values[name])

    def hash_value(self) -> int:
        """CRC32 over name bytes and the four wire bytes of every value, in index order."""
        crc = 0
        for name in self._names:
            d = self._defs[name]
            crc = zlib.crc32(name.encode("ascii"), crc)
            if d.type == ParamType.INT32:
                raw = struct.pack("<i", int(self._values[name]))
            else:
                raw = struct.pack("<f", self._values[name])
            crc = zlib.crc32(raw, crc)
        return crc & 0xFFFFFFFF

    # ------------------------------------------------------------------ updates
    def set_default(self, name: str, value: float) -> None:
        """Change ``name``'s default, as a PX4 airframe file's ``param set-default`` does: a
        value never assigned (by PARAM_SET or the saved file) follows, an assigned one stays."""
        if name not in self._assigned:
            self._values[name] = float(value)
        self._defs[name] = dataclasses.replace(self._defs[name], default=float(value))

    def check(self, name: str, value: float) -> str:
        """'' if ``value`` may be assigned to ``name``, else the reason it may not."""
        d = self._defs.get(name)
        if d is None:
            return f"unknown param {name}"
        try:
            v = float(value)
        except (TypeError, ValueError):
            return f"{name}: not a number"
        if not math.isfinite(v):
            return f"{name}: value not finite"
        if d.type == ParamType.INT32:
            if v != int(v) or not (-(2**31) <= v < 2**31):
                return f"{name}: not an int32"
        elif abs(v) > 3.4e38:
            return f"{name}: out of float range"
        if (d.min is not None and v < d.min) or (d.max is not None and v > d.max):
            return f"{name}: {v:g} outside [{d.min}, {d.max}]"
        return ""

    def set(self, name: str, value: float) -> bool:
        """Assign after :meth:`check`; persists on change. False (and unchanged) if rejected."""
        reason = self.check(name, value)
        if reason:
            log.warning("param set rejected: %s", reason)
            return False
        d = self._defs[name]
        v = (
            float(int(value))
            if d.type == ParamType.INT32
            else float(struct.unpack("<f", struct.pack("<f", float(value)))[0])
        )
        self._assigned.add(name)
        if v != self._values[name]:
            self._values[name] = v
            self._save()
        return True

    # ------------------------------------------------------------------ persistence
    def _load(self) -> None:
        if self.path is None or not self.path.exists():
            return
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError) as exc:
            log.error("cannot read %s (%s); using defaults", self.path, exc)
            return
        if not isinstance(data, dict):
            log.error("%s is not a JSON object; using defaults", self.path)
            return
        for name, value in data.items():
            if not isinstance(name, str) or name not in self._defs:
                log.warning("%s: ignoring unknown param %r", self.path, name)
                continue
            reason = self.check(name, value)
            if reason:
                log.warning("%s: ignoring %s", self.path, reason)
                continue
            d = self._defs[name]
            self._values[name] = float(int(value)) if d.type == ParamType.INT32 else float(value)
            self._assigned.add(name)

    def _save(self) -> None:
        if self.path is None:
            return
        changed = {
            n: (int(v) if self._defs[n].type == ParamType.INT32 else v)
            for n, v in self._values.items()
            if v != self._defs[n].default
        }
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=self.path.name, suffix=".tmp", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(changed, fh, indent=1, sort_keys=True)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            log.error("cannot write %s: %s", self.path, exc)
            with contextlib.suppress(OSError):
                os.unlink(tmp)
