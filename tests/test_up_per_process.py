"""``quadsil up --realtime --vehicles 3 --per-process 2``: two swarm hosts of vehicles (2 + 1)
and two of autopilots, and each hosted one keeps what its own process would have: every
vehicle's truth on Zenoh, a signed HEARTBEAT on every autopilot's API link, and after the stop
every vehicle's run directory with its time series and a manifest ended with a reason, its
own seed and the command that would run it alone."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from endpoint_harness import Client
from up_harness import running_up
from zenoh_harness import private_mesh

from quadsil.autopilot.mavlink.endpoint import instance_ports
from quadsil.bridge.mavlink.signing import enable_signing
from quadsil.bridge.zenoh.session import open_session
from quadsil.bridge.zenoh.telemetry_schema import Topic, topic_key, vehicle_name

pytestmark = pytest.mark.e2e

KEY = bytes(range(7, 39))
N = 3


def test_per_process_hosts_keep_logs_zenoh_and_signing(tmp_path):
    keyfile = tmp_path / "mavlink.key"
    keyfile.write_bytes(KEY)
    out = tmp_path / "out"
    extra = ("--per-process", "2", "--out", str(out), "--signing-key", str(keyfile))
    with private_mesh() as (endpoint, _mesh), running_up(
            tmp_path, N, None, (*extra, "--zenoh-connect", endpoint),
            candidates=(6, 7, 3, 4, 5, 2, 1, 0), processes=4) as (first, _proc, children):
        names = {vehicle_name(i): i for i in range(first, first + N)}
        truth_t: dict[int, list[float]] = {i: [] for i in names.values()}
        lock = threading.Lock()
        session = open_session(mode="client", connect=[endpoint])
        clients = []
        try:
            def on_truth(sample) -> None:
                i = names.get(str(sample.key_expr).split("/")[1])
                if i is not None:
                    with lock:
                        truth_t[i].append(json.loads(sample.payload.to_bytes())["t"])

            subs = [session.declare_subscriber(topic_key(n, Topic.TRUTH), on_truth)
                    for n in names]
            for i in names.values():  # each hosted autopilot signs what it sends
                c = Client(bind_port=instance_ports(i)["api"][1])
                clients.append(c)
                enable_signing(c.parser, KEY, sign_outgoing=False, allow_unsigned=None)
                hb = c.recv("HEARTBEAT", timeout=30.0)
                assert hb is not None and hb.get_srcSystem() == i + 1, i
                assert hb.get_signed() and c.parser.signing.badsig_count == 0, i
            deadline = time.monotonic() + 60.0
            while True:  # a second of every vehicle's truth, on simulated time
                with lock:
                    spans = {i: (t[-1] - t[0] if len(t) > 1 else 0.0)
                             for i, t in truth_t.items()}
                if min(spans.values()) >= 1.0:
                    break
                assert time.monotonic() < deadline, spans
                time.sleep(0.1)
            for s in subs:
                s.undeclare()
        finally:
            for c in clients:
                c.close()
            session.close()
        hosts = [" ".join(p.cmdline()[2:4]) for p in children]
        assert sorted(hosts) == ["quadsil.runtime.swarm_host autopilots"] * 2 + [
            "quadsil.runtime.swarm_host vehicles"] * 2, hosts
    for i in range(first, first + N):
        run = out / f"vehicle-{i}"
        manifest = json.loads((run / "manifest.json").read_text())
        assert manifest["ended"] == "stopped", manifest["ended"]
        assert manifest["reason"] == "stopped by SIGTERM" and manifest["ended_utc"]
        assert manifest["seed"] == i - first and manifest["mode"] == "realtime"
        assert manifest["command"][:2] == ["quadsil", "vehicle"]
        assert manifest["command"][manifest["command"].index("--instance") + 1] == str(i)
        assert manifest["deadlines"]["steps"] > 0
        steps = np.load(run / "steps_00000.npz")
        assert list(steps["columns"]) == manifest["logs"]["steps"]
        assert len(steps["data"]) > 0 and manifest["final"]["time_s"] > 0
    assert not [f for f in out.rglob("*") if f.name.endswith(".tmp")]
