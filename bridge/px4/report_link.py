"""What PX4 SITL reports, on Zenoh: a MAVLink link of its own per PX4 instance.

PX4's GCS link goes to UDP 14550 (ground stations) and its API link to 14540+i (MAVSDK
scripts), so :func:`start_report_link` asks a running PX4 for one more through PX4's own
client (``px4-mavlink --instance i start -u 15380+i -o 15480+i -m onboard``, then ODOMETRY
at 50 Hz on it), and :class:`Px4Reporter` listens on UDP 127.0.0.1:15480+i: ODOMETRY becomes
``quadsil/v<i>/state`` (stamped with PX4's time, the vehicle's in lockstep), HEARTBEAT,
EXTENDED_SYS_STATE and SYS_STATUS become ``status``. ``quadsil up --autopilot px4`` runs one
per vehicle; the vehicles' own processes publish their truth.
"""

from __future__ import annotations

import logging
import subprocess
import threading
from pathlib import Path

from pymavlink import mavutil

from quadsil.bridge.offboard.odometry import state_from_odometry
from quadsil.bridge.px4.sitl import Px4Build, Px4SitlError
from quadsil.bridge.zenoh import telemetry_schema as ts

log = logging.getLogger(__name__)

#: PX4's end of the report link (UDP 127.0.0.1:15380+i) and ours (15480+i).
REPORT_PX4_PORT_BASE = 15380
REPORT_PORT_BASE = 15480
#: ODOMETRY on the report link (Hz); the state topic's rate limits what is published.
REPORT_ODOMETRY_HZ = 50
#: MAV_LANDED_STATE -> the status topic's words.
LANDED = {0: "undefined", 1: "on_ground", 2: "in_air", 3: "takeoff", 4: "landing"}


def report_port(instance: int) -> int:
    """The UDP port the reporter of PX4 instance ``instance`` listens on."""
    return REPORT_PORT_BASE + instance


def start_report_link(build: Px4Build, instance: int, cwd: Path) -> None:
    """Start the report link in the running PX4 ``instance`` (Px4SitlError naming PX4's
    answer if it refuses)."""
    px4_port, port = str(REPORT_PX4_PORT_BASE + instance), str(report_port(instance))
    client = str(build.binary.parent / "px4-mavlink")
    for args in (["start", "-x", "-u", px4_port, "-o", port, "-r", "400000", "-m", "onboard"],
                 ["stream", "-u", px4_port, "-s", "ODOMETRY", "-r", str(REPORT_ODOMETRY_HZ)]):
        done = subprocess.run([client, "--instance", str(instance), *args], cwd=cwd,
                              capture_output=True, text=True, timeout=20, check=False)
        if done.returncode != 0:
            raise Px4SitlError(f"PX4 instance {instance} refused 'mavlink {' '.join(args)}': "
                               f"{(done.stdout + done.stderr).strip()[-200:]}")


class Px4Reporter:
    """Listens on :func:`report_port` and publishes PX4's estimate and status (module doc).
    Bind it before :func:`start_report_link`, so that nothing PX4 sends is lost."""

    def __init__(self, instance: int, publisher) -> None:
        self.instance, self.publisher = instance, publisher
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{report_port(instance)}",
                                               dialect="common")
        self.armed, self.custom_mode, self.system_status = False, 0, 0
        self.landed, self.battery = "undefined", (None, None, None)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"px4-report-{instance}",
                                        daemon=True)

    def start(self) -> Px4Reporter:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError) as exc:  # a malformed datagram: said, skipped
                log.warning("PX4 %d report link: %s", self.instance, exc)
                continue
            if msg is not None:
                self._on_message(msg)

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "ODOMETRY":
            sample = state_from_odometry(msg)
            if sample is None:
                return
            t_s = sample.time_usec * 1e-6  # PX4's time: the vehicle's in lockstep
            self.publisher.publish(ts.Topic.STATE, t_s, lambda: ts.state_from_sample(sample))
            self.publisher.publish(ts.Topic.STATUS, t_s, self._status)
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.custom_mode, self.system_status = int(msg.custom_mode), int(msg.system_status)
        elif kind == "EXTENDED_SYS_STATE":
            self.landed = LANDED.get(int(msg.landed_state), "undefined")
        elif kind == "SYS_STATUS":
            pct = int(msg.battery_remaining)
            self.battery = (msg.voltage_battery * 1e-3 if msg.voltage_battery != 65535 else None,
                            msg.current_battery * 1e-2 if msg.current_battery >= 0 else None,
                            pct / 100.0 if 0 <= pct <= 100 else None)

    def _status(self) -> ts.Status:
        volts, amps, remaining = self.battery
        critical = self.system_status in (mavutil.mavlink.MAV_STATE_CRITICAL,
                                          mavutil.mavlink.MAV_STATE_EMERGENCY)
        return ts.Status(armed=self.armed, mode=ts.mode_name(self.custom_mode),
                         landed_state=self.landed, failsafe=critical,
                         battery_voltage_v=volts, battery_current_a=amps,
                         battery_remaining=remaining, system_status=self.system_status)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.conn.close()
        self.publisher.close()
