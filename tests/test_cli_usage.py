"""Options that only work with another one say so instead of being ignored; a followed file that does not
exist is said to be missing while the monitor waits for it."""

from __future__ import annotations

from pathlib import Path

import pytest

from svfdi_stream.cli import main

ROOT = Path(__file__).resolve().parents[1]
REC = ROOT / "recordings" / "chain4-k2-drop.mcap"
SIG = ROOT / "recordings" / "chain4.signature.json"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["replay", str(REC), "--signature", str(SIG), "--speed", "10"], "--speed works only with --realtime"),
        (["simulate", "--plant", "chain4", "--duration", "5", "--speed", "10"], "--speed works only with --realtime"),
        (["simulate", "--plant", "chain4", "--duration", "5", "--flush-s", "2"],
         "--flush-s works only with --realtime"),
        (["simulate", "--plant", "chain4", "--duration", "5", "--impulse-period", "2"],
         "--impulse-period works only with --excitation impulse"),
    ],
)
def test_an_option_without_the_one_it_needs_is_refused(tmp_path, capsys, argv, needle):
    out = tmp_path / "out.mcap"
    assert main([*argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not out.exists()


def test_speed_with_realtime_is_accepted(tmp_path, capsys):
    out = tmp_path / "rt.mcap"
    assert main(["simulate", "--plant", "chain4", "--duration", "2", "--realtime", "--speed", "100",
                 "-o", str(out)]) == 0
    assert out.exists()


def test_following_a_missing_file_says_it_is_missing_and_waits(tmp_path, capsys):
    missing = tmp_path / "lve.mcap"  # a typo of live.mcap
    # the notice comes after each 10 s of waiting (a logger started at the same time creates it before that)
    assert main(["monitor", str(missing), "--follow", "--signature", str(SIG), "--idle-timeout", "11"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == f"svfdi monitor: {missing} does not exist yet; still waiting (Ctrl-C to stop)"
    assert "no file appeared in 11 seconds" in err[-1]
