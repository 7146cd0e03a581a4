"""Each command of the README given bad input: one line on stderr naming the cause (and the
fix), a non-zero exit, no traceback, no Rust source path of zenoh, and no run directory left
saying ``running``. In-process (``quadsil.cli.main``), so every case fails before any long
work starts, as the user sees it; the instance is a free one, so that the cause is the bad
value and not a port that another run on the machine holds."""

from __future__ import annotations

import json

import pytest
from autopilot_harness import free_instance

from quadsil.cli import main

#: (argv, words the line must hold); {i} a free instance, {out} a fresh directory.
CASES = [
    (["sim", "nope"], ("unknown mission 'nope'", "choose from")),
    (["sim", "circle", "--controller", "nope", "--out", "{out}"], ("unknown controller 'nope'",)),
    (["sim", "circle", "--disturbance", "x=bogus:1", "--out", "{out}"],
     ("unknown disturbance kind 'bogus'",)),
    (["sim", "circle", "--json", "/dev/null/x.json", "--out", "{out}"], ("/dev/null",)),
    (["sim", "circle", "--out", "/dev/null/x"], ("/dev/null/x", "Not a directory")),
    (["controllers", "extra"], ("unrecognized arguments: extra",)),
    (["compare", "--controllers", "rfbl,nope", "--out", "{out}"], ("unknown controller 'nope'",)),
    (["compare", "--scenarios", "nope", "--out", "{out}"], ("unknown scenario 'nope'",)),
    (["paper", "--out", "/dev/null/x"], ("/dev/null/x",)),
    (["fly", "nope"], ("unknown mission 'nope'",)),
    (["fly", "circle", "--controller", "nope", "--instance", "{i}", "--out", "{out}"],
     ("unknown controller 'nope'", "package.module:Class")),
    (["fly", "circle", "--speed", "-1", "--instance", "{i}", "--out", "{out}"],
     ("--speed", "positive")),
    (["fly", "circle", "--instance", "100"], ("--instance", "0..99", "'100'")),
    (["fly", "circle", "--no-plot", "--zenoh-connect", "udp/127.0.0.1:7447"],
     ("--zenoh-connect", "only tcp and tls")),
    (["fly", "circle", "--controller", "lqr", "--controller-param", "nope=1", "--instance",
      "{i}", "--out", "{out}"], ("nope",)),
    (["fly", "circle", "--autopilot", "px4", "--pin-cpus", "--instance", "{i}", "--out",
      "{out}"], ("--pin-cpus", "taskset")),
    (["up", "--vehicles", "0"], ("--vehicles", "between 1 and")),
    (["up", "--speed", "0"], ("--speed", "positive")),
    (["up", "--controller", "nope", "--first-instance", "{i}"], ("unknown controller 'nope'",)),
    (["up", "--first-instance", "99", "--vehicles", "2"], ("0..99",)),
    (["up", "--autopilot", "px4", "--realtime"], ("--realtime is for the embedded autopilot",)),
    (["up", "--zenoh-connect", "tcp/127.0.0.1:1", "--first-instance", "{i}"],
     ("nothing answers at tcp/127.0.0.1:1", "start the router")),
    (["vehicle", "--airframe", "nope"], ("--airframe", "invalid choice")),
    (["vehicle", "--instance", "{i}", "--home", "100,0,0", "--out", "{out}"],
     ("--home", "out of range")),
    (["vehicle", "--instance", "{i}", "--utc-start", "x", "--out", "{out}"], ("--utc-start",)),
    (["vehicle", "--instance", "{i}", "--quiet-boot", "nan", "--out", "{out}"],
     ("--quiet-boot", ">= 0")),
    (["vehicle", "--zenoh", "tcp/127.0.0.1:7447"], ("--zenoh-connect tcp/127.0.0.1:7447",)),
    (["autopilot", "--instance", "{i}", "--pace", "0"], ("--pace", "positive")),
    (["autopilot", "--instance", "{i}", "--hil-port", "70000"], ("--hil-port", "65535")),
    (["autopilot", "--instance", "{i}", "--signing-key", "{out}/none"],
     ("--signing-key", "cannot read")),
    (["record", "--duration", "0"], ("--duration", "positive")),
    (["record", "--key", "a//b", "--duration", "1"], ("--key 'a//b'", "not a key expression")),
    (["record", "--connect", "tcp/127.0.0.1:7447"], ("--connect", "--zenoh-connect")),
    (["record", "--zenoh-connect", "tcp/10.0.0.1:7447"], ("not on 127.0.0.1", "--allow-remote")),
    (["router", "--zenoh-listen", "tcp/0.0.0.0:7447"], ("not on 127.0.0.1", "--allow-remote")),
    (["router", "--listen", "tcp/127.0.0.1:7447"], ("--listen", "--zenoh-listen")),
    (["montecarlo", "circle", "-n", "0", "--out", "{out}"], ("-n", "at least 1")),
    (["montecarlo", "circle", "-n", "2", "--vary", "bogus=uniform:0:1", "--out", "{out}"],
     ("unknown vary field 'bogus'", "choose from")),
    (["bench", "nope"], ("invalid choice: 'nope'",)),
    (["bench", "fly", "--repeat", "0"], ("--repeat", "at least 1")),
]


def _main(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's errors exit from parse_args
        return int(exc.code or 0)


@pytest.mark.parametrize("argv, words", CASES, ids=[" ".join(c[0][:3]) for c in CASES])
def test_bad_input_is_one_line(tmp_path, capsys, argv, words):
    out = tmp_path / "run"
    i = str(free_instance()) if "{i}" in argv else ""
    code = _main([a.replace("{i}", i).replace("{out}", str(out)) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1, err
    assert err[0].startswith("quadsil: error: "), err
    assert all(w in err[0] for w in words), err[0]
    assert "Traceback" not in err[0] and ".rs:" not in err[0], err[0]
    for manifest in tmp_path.rglob("manifest.json"):
        assert json.loads(manifest.read_text())["ended"] != "running", manifest


@pytest.mark.parametrize("script, argv, words", [
    ("zenoh_common", ["--zenoh-connect", "tcp/127.0.0.1:1", "--duration", "1"],
     ("no quadsil Zenoh session at tcp/127.0.0.1:1", "quadsil up")),
    ("mavsdk_common", ["--connection", "garbage"], ("not a MAVSDK connection URL",)),
])
def test_mission_scripts_fail_in_one_line(capsys, script, argv, words):
    """The README's example scripts: a session nobody serves, a connection URL MAVSDK cannot
    open (checked before MAVSDK's server starts and logs)."""
    import importlib

    module = importlib.import_module(f"quadsil.missions.scripts.{script}")
    assert module.main("circle", argv) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(w in err[0] for w in words), err
    assert ".rs:" not in err[0]


@pytest.mark.parametrize("argv, words", [
    (["--instance", "12"], ("--instance 12", "0..9")),
    (["--connection", "garbage"], ("not a MAVSDK connection URL",)),
    (["--start-at", "1"], ("--start-at 1", "at least 1.5 s")),
    (["--duration", "0"], ("--duration 0", "positive")),
])
def test_the_mavsdk_lockstep_script_fails_in_one_line(capsys, argv, words):
    """missions/scripts/mavsdk_lockstep_circle.py: bad options before MAVSDK starts."""
    from quadsil.missions.scripts import mavsdk_lockstep_circle

    assert mavsdk_lockstep_circle.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(w in err[0] for w in words), err
