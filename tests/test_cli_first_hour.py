"""What a new user meets first: one line naming the cause and the fix for values a user can
get wrong, before anything starts; ``-v`` after the subcommand; help without markup."""

from __future__ import annotations

import pytest

from quadsil.cli import build_parser, main


@pytest.mark.parametrize("argv, words", [
    (["fly", "circle", "--connect-timeout", "-1"], ("--connect-timeout", "positive", "-1.0")),
    (["fly", "circle", "--ready-timeout", "nan"], ("--ready-timeout", "positive", "nan")),
    (["fly", "circle", "--signing-key", "{key}"],
     ("not all hexadecimal", "32 raw bytes or 64 hex")),
])
def test_bad_value_is_one_line_before_anything_starts(tmp_path, capsys, argv, words):
    key = tmp_path / "key"
    key.write_text("z" * 64 + "\n")  # 64 characters, not hex
    run = tmp_path / "run"
    code = main([a.replace("{key}", str(key)) for a in argv] + ["--out", str(run)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("quadsil: error: "), err
    assert all(w in err[0] for w in words), err[0]
    assert not run.exists()


def test_verbose_anywhere_and_plain_help(capsys):
    parser = build_parser()
    assert parser.parse_args(["fly", "circle", "-v"]).verbose == 1
    assert parser.parse_args(["-v", "sim", "step"]).verbose == 1
    assert parser.parse_args(["bench", "sim", "-vv"]).verbose == 2
    assert parser.parse_args(["sim", "step"]).verbose == 0
    with pytest.raises(SystemExit):
        parser.parse_args(["--help"])
    assert "``" not in capsys.readouterr().out


@pytest.mark.parametrize("argv, option", [
    (["fly", "circle", "--instance", "{i}"], "--instance"),
    (["up", "--first-instance", "{i}"], "--first-instance"),
    (["autopilot", "--instance", "{i}"], "--instance"),
])
def test_a_taken_port_is_named_with_the_option_to_change(tmp_path, capsys, argv, option):
    """Another program holds instance i's GCS port: the command says which port, and how to
    pick others, before it starts anything."""
    import socket

    from autopilot_harness import free_instance

    i = free_instance()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        holder.bind(("127.0.0.1", 18570 + i))
        code = main([a.replace("{i}", str(i)) for a in argv] + (
            ["--out", str(tmp_path / "run")] if argv[0] in ("fly", "up") else []))
    finally:
        holder.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert f"instance {i}: GCS udp port {18570 + i} is in use" in err[0]
    assert err[0].endswith(f"try another {option}")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("argv, option", [
    (["up", "--speed", "max", "--first-instance", "{i}"], "--first-instance"),
    (["autopilot", "--participants", "--instance", "{i}"], "--instance"),
])
def test_a_taken_participant_port_is_named(tmp_path, capsys, argv, option):
    """In lockstep the embedded autopilot takes participants on UDP 4560+i: another program
    holding it is named as the GCS port is, before anything starts."""
    import socket

    from autopilot_harness import free_instance

    i = free_instance()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        holder.bind(("127.0.0.1", 4560 + i))
        code = main([a.replace("{i}", str(i)) for a in argv] + (
            ["--out", str(tmp_path / "run")] if argv[0] == "up" else []))
    finally:
        holder.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert f"instance {i}: lockstep participant udp port {4560 + i} is in use" in err[0], err
    assert err[0].endswith(f"try another {option}")
    assert not (tmp_path / "run").exists()


def test_a_vehicle_that_cannot_listen_ends_its_manifest(tmp_path, capsys):
    """The run directory of a vehicle that failed to start says so (not ``running``)."""
    import json
    import socket

    from autopilot_harness import free_instance

    i = free_instance()
    holder = socket.socket()
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # past TIME_WAITs: free
    try:
        holder.bind(("127.0.0.1", 4560 + i))
        holder.listen()
        code = main(["vehicle", "--instance", str(i), "--out", str(tmp_path / "v")])
    finally:
        holder.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f"cannot listen on 127.0.0.1:{4560 + i}" in err[0]
    assert err[0].endswith("try another --instance or --port"), err[0]
    manifest = json.loads((tmp_path / "v" / "manifest.json").read_text())
    assert manifest["ended"] == "failed to start" and manifest["ended_utc"]
    assert "cannot listen" in manifest["reason"]
    assert not list((tmp_path / "v").glob("*.tmp"))


def test_up_without_out_writes_nothing(tmp_path, monkeypatch, capsys):
    """``quadsil up``'s help says no logs without --out: it starts its vehicles with --no-log,
    and a vehicle with --no-log and no --out writes no run directory (it wrote
    runs/vehicle-*/manifest.json); shown on a vehicle that cannot start, which writes its
    manifest otherwise."""
    import socket

    from autopilot_harness import free_instance

    from quadsil.commands import up

    args = build_parser().parse_args(["up", "--first-instance", "2", "--vehicles", "2"])
    vehicles = [cmd for name, cmd in up._commands(args) if name.startswith("vehicle")]
    assert len(vehicles) == 2 and all("--no-log" in c and "--out" not in c for c in vehicles)
    monkeypatch.chdir(tmp_path)
    i = free_instance()
    holder = socket.socket()
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # past TIME_WAITs: free
    try:
        holder.bind(("127.0.0.1", 4560 + i))
        holder.listen()
        assert main(["vehicle", "--instance", str(i), "--no-log"]) == 2
    finally:
        holder.close()
    assert "cannot listen" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_tables_line_up_and_files_are_readable(tmp_path):
    """Numbers of any width stay apart in the indices table; files quadsil writes get the
    user's usual permissions (0644 with the usual umask), not a temporary file's 0600."""
    import os
    import stat

    from quadsil.runtime.offline_runs import format_axes_table
    from quadsil.runtime.rundir import write_json_atomic

    cell = {"iae": -1.687e-07, "itae": 1.711e-07, "ise": 12345.6, "itse": 0.1, "ts": None,
            "rms": 1e-9, "max": 2.0}
    lines = format_axes_table({a: cell for a in ("x", "y", "z", "yaw")}).splitlines()
    assert lines[1].split() == ["x", "-1.687e-07", "1.711e-07", "1.235e+04", "0.1000", "-",
                                "1.000e-09", "2.000"]
    assert len({len(line) for line in lines}) == 1  # one width: the columns line up
    old = os.umask(0o022)
    try:
        write_json_atomic(tmp_path / "a.json", {"x": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644


def test_montecarlo_without_a_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    """A --scheduler nobody answers at: one line naming it and the fix, nothing written (it
    waited 30 s and printed 17 frames)."""
    pytest.importorskip("distributed")
    from quadsil.runtime import montecarlo

    monkeypatch.setattr(montecarlo, "SCHEDULER_TIMEOUT_S", 1.0)
    out = tmp_path / "mc"
    code = main(["montecarlo", "circle", "-n", "2", "--scheduler", "tcp://127.0.0.1:1",
                 "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "no Dask scheduler answers at tcp://127.0.0.1:1 within 1 s" in err[0]
    assert "dask scheduler --host 127.0.0.1" in err[0] and not out.exists()


def test_every_option_has_help():
    """``--help`` of every command (and every benchmark) says what each option is."""
    import argparse

    missing = []

    def walk(parser: argparse.ArgumentParser, path: list[str]) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, child in action.choices.items():
                    walk(child, [*path, name])
            elif not action.help and action.dest != "help":
                missing.append(" ".join([*path, *action.option_strings]) or action.dest)

    walk(build_parser(), ["quadsil"])
    assert missing == [], missing


def test_a_command_alone_parses_and_helps_as_the_whole_line():
    """``quadsil <command>`` builds only that command's parser (its imports alone): the help
    of every command and subcommand is the whole parser's, to the character."""
    import argparse

    from quadsil.cli import COMMANDS, _command_named

    whole = build_parser()
    assert _command_named(["-vv", "--verbose", "fly", "circle"]) == "fly"
    assert _command_named(["--help"]) is None and _command_named(["flyy"]) is None
    compared = 0
    for name, child in whole._subparsers._group_actions[0].choices.items():
        alone = build_parser([name])
        sub = alone._subparsers._group_actions[0].choices
        assert list(sub) == [name] and sub[name].format_help() == child.format_help(), name
        nested = [a for a in child._actions if isinstance(a, argparse._SubParsersAction)]
        for action in nested:
            mine = next(a for a in sub[name]._actions
                        if isinstance(a, argparse._SubParsersAction))
            for leaf, parser in action.choices.items():
                assert mine.choices[leaf].format_help() == parser.format_help(), (name, leaf)
        compared += 1
    assert compared == len(COMMANDS)


def test_counted_progress_says_runs_done_and_time_left(monkeypatch):
    """Campaigns and reports: ``[k/n] label, <time> left`` rewritten in place, a newline at
    the end; the pace counts only this run's units (a resumed campaign)."""
    import io

    from quadsil.runtime import progress_line

    clock = iter([100.0, 130.0, 160.0])
    monkeypatch.setattr(progress_line.time, "perf_counter", lambda: next(clock))
    stream = io.StringIO()
    shown = progress_line.CountProgress(10, enabled=True, stream=stream, start=4)
    shown.show(4, "runs done")  # resumed: 4 of 10 already there
    shown.show(5, "runs done")  # 30 s for one run: 5 left
    shown.show(10, "runs done")
    lines = stream.getvalue().split("\r")[1:]
    assert lines[0].strip() == f"[4/10] runs done ({progress_line.FIRST_RUN})"
    assert lines[1].strip() == "[5/10] runs done, 2 min 30 s left"
    assert lines[2].startswith("[10/10] runs done") and lines[2].endswith("\n")
    assert progress_line.format_duration(7300) == "2 h 01 min"


def test_fly_progress_says_it_waits_and_that_a_first_run_compiles():
    """Before the first sample the line says what it waits for and that a first run on a
    machine compiles (once); then the autopilot's time, the mission's and the phase."""
    import time
    from types import SimpleNamespace

    from quadsil.bridge.offboard.offboard_node import Phase
    from quadsil.commands.fly import _Flight
    from quadsil.runtime.progress_line import FIRST_RUN

    node = SimpleNamespace(last_sample=None, t_mission=3.25, phase=Phase.MISSION,
                           cfg=SimpleNamespace(duration=20.0))
    flight = SimpleNamespace(node=node, wall0=time.perf_counter() - 2.0,
                             _progress_origin=None)
    assert _Flight._progress_text(flight) == f"waiting for the autopilot, 2 s ({FIRST_RUN})"
    node.last_sample = SimpleNamespace(time_usec=18_250_000)
    assert _Flight._progress_text(flight) == ("autopilot t = 18.2 s, mission 3.2 / 20 s, "
                                              "phase mission")
