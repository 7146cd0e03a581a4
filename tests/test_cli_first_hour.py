"""What a new user meets first: one line naming the cause and the fix for values a user can
get wrong, before anything starts; ``-v`` after the subcommand; help without markup."""

from __future__ import annotations

import pytest

from quadsil.cli import build_parser, main


@pytest.mark.parametrize("argv, words", [
    (["fly", "circle", "--connect-timeout", "-1"], ("--connect-timeout", "positive", "-1.0")),
    (["fly", "circle", "--ready-timeout", "nan"], ("--ready-timeout", "positive", "nan")),
    (["fly", "circle", "--signing-key", "{key}"], ("not all hexadecimal", "32 raw bytes or 64 hex")),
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
