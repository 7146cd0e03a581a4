"""The five MAVSDK example scripts fly their missions to completion against ``quadsil up``
(offboard position setpoints: the autopilot's own position control as the baseline), each for
its first 5 s: the same script, connection, offboard loop and indices as a whole mission. Then
the lockstep participant script (mavsdk_lockstep_circle.py) flies 3 s of the circle with
attitude setpoints, in the lockstep of the embedded autopilot (``quadsil up`` in lockstep takes
participants; the autopilot echoes the PING that proves each answer, as PX4 does)."""

from __future__ import annotations

import importlib
import math

import pytest
from up_harness import running_up

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

#: COM_OF_LOSS_T = 1 s simulated is 0.33 s wall at 3x: room for a loaded CI machine, since
#: MAVSDK resends setpoints on the wall clock.
SPEED = 3.0


def test_every_mavsdk_example_flies_its_mission(tmp_path):
    pytest.importorskip("mavsdk")
    with running_up(tmp_path, speed=SPEED) as (first, _proc, _children):
        connection = f"udpin://127.0.0.1:{14540 + first}"
        for mission in ("step", "circle", "eight", "square", "spiral"):
            script = importlib.import_module(f"quadsil.missions.scripts.mavsdk_{mission}")
            duration = 5.0
            result = script.run(connection, duration)
            # the last sample before the end (odometry comes at ~30 Hz, later under load)
            assert duration - 1.0 < result["t_s"] <= duration, (mission, result["t_s"])
            assert result["samples"] > 10 * duration  # >= 10 Hz of telemetry-paced setpoints
            for axis, idx in result["axes"].items():
                assert math.isfinite(idx["iae"]), (mission, axis)
            # the position controller tracks: errors bounded by the reference's own steps
            axes = result["axes"]
            assert axes["z"]["rms"] < 0.6, (mission, axes["z"])
            assert axes["yaw"]["rms"] < 0.2, (mission, axes["yaw"])
            assert max(axes[a]["rms"] for a in ("x", "y")) < 1.5, (mission, axes)
        from quadsil.missions.scripts.mavsdk_lockstep_circle import fly_lockstep

        result = fly_lockstep("circle", first, start_at_s=1.5, duration_s=3.0, land=False)
        ls = result["lockstep"]
        assert ls["joined"] and ls["late_releases_in_mission"] == 0, ls
        assert ls["echoes"] >= result["samples"], ls  # every mission answer proven
        assert result["t_s"] >= 3.0 - 0.01 and result["samples"] > 240 * 3.0  # ODOMETRY 250 Hz
        axes = result["axes"]  # from where the spiral left the vehicle, not the circle's start
        assert all(math.isfinite(axes[a]["iae"]) for a in axes), axes
        assert max(axes[a]["rms"] for a in ("x", "y", "z")) < 3.0, axes
        assert axes["yaw"]["rms"] < 0.2, axes["yaw"]
