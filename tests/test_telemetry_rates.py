"""``--telemetry-rate TOPIC=HZ``: parsing, per-process overrides, one-line errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from quadsil.bridge.zenoh.telemetry import (
    parse_rate_items,
    with_rate_overrides,
)
from quadsil.bridge.zenoh.telemetry_schema import Topic


def test_items_parse_and_apply_only_to_the_topics_a_process_publishes():
    over = parse_rate_items(["truth=125", "status=0", " tracking = 20 "])
    assert over == {Topic.TRUTH: 125.0, Topic.STATUS: 0.0, Topic.TRACKING: 20.0}
    vehicle = with_rate_overrides({"state": 0.0, "status": 0.0, "tracking": 0.0}, over)
    assert vehicle[Topic.TRUTH] == 125.0  # the vehicle's topic takes the override
    assert vehicle[Topic.STATUS] == 0.0 and vehicle[Topic.TRACKING] == 0.0  # not its topics
    assert vehicle[Topic.ACTUATORS] == 50.0  # untouched default


@pytest.mark.parametrize("item, reason", [
    ("truth", "is not TOPIC=HZ"),
    ("truth=fast", "is not a number"),
    ("truth=-1", "finite number >= 0"),
    ("truth=nan", "finite number >= 0"),
    ("events=5", "events are not rate limited"),
    ("speed=5", "unknown telemetry topic 'speed'"),
])  # fmt: skip
def test_bad_items_are_refused_with_a_reason(item, reason):
    with pytest.raises(ValueError, match=reason):
        parse_rate_items([item])


def test_cli_refuses_a_bad_rate_before_anything_starts():
    proc = subprocess.run([sys.executable, "-m", "quadsil", "up", "--telemetry-rate", "x=1"],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "quadsil: error: --telemetry-rate: unknown telemetry topic 'x' (choose from truth, "
        "state, status, reference, setpoint, tracking, actuators)"
    ]
