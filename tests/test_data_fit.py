"""Data that cannot fit a signature or a model are refused or flagged, and every displayed drift says which
estimate it is: the rate check, the "does not look like the plant" warning, learn --model against ERA modes,
out-of-range drifts, `at raise` / `latest` labels, and alarms without a ranking that say why."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from svfdi_stream.cli import main
from svfdi_stream.commands.replay import format_summary, no_ranking_reason
from svfdi_stream.results import AlarmEvent, Hypothesis, drift_text, hypothesis_text

ROOT = Path(__file__).resolve().parents[1]
CHAIN4_SIG = ROOT / "recordings" / "chain4.signature.json"
COUPLED_SIG = ROOT / "recordings" / "paper-coupled.signature.json"


def _simulate(tmp_path, name, *args):
    out = tmp_path / name
    assert main(["simulate", *args, "-o", str(out)]) == 0
    return out


def test_a_recording_at_another_rate_is_refused_naming_both_rates(tmp_path, capsys):
    rec = _simulate(tmp_path, "50hz.mcap", "--plant", "chain4", "--duration", "120", "--rate", "50", "--seed", "3")
    capsys.readouterr()
    for cmd in (["replay", str(rec)], ["monitor", str(rec)]):
        assert main([*cmd, "--signature", str(CHAIN4_SIG)]) == 2
        out = capsys.readouterr()
        lines = [ln for ln in out.err.splitlines() if "error" in ln]
        assert len(lines) == 1 and "Traceback" not in out.err, out.err
        assert "recorded at 50 Hz" in lines[0] and "learned at 100 Hz" in lines[0] and str(rec) in lines[0]
        assert "drift" not in out.out  # nothing was replayed against the wrong rate


def test_another_plant_against_a_signature_is_flagged(tmp_path, capsys):
    # same channel names (q1-q3) and rate, but paper-uncoupled data against the paper-coupled signature
    rec = _simulate(tmp_path, "unc.mcap", "--plant", "paper-uncoupled", "--duration", "600", "--rate", "20",
                    "--seed", "3", "--encoding", "ros2-jointstate")
    capsys.readouterr()
    assert main(["replay", str(rec), "--signature", str(COUPLED_SIG)]) == 0
    err = capsys.readouterr().err
    assert "warning: this does not look like the plant the signature was learned on" in err
    assert main(["monitor", str(rec), "--signature", str(COUPLED_SIG), "--json-lines"]) == 0
    events = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    warnings = [e for e in events if e["event"] == "warning"]
    assert len(warnings) == 1 and "does not look like the plant" in warnings[0]["message"]


def test_the_bundled_fault_is_not_flagged(capsys):
    rec = ROOT / "recordings" / "paper-coupled-k3-drop.mcap"
    assert main(["replay", str(rec), "--signature", str(COUPLED_SIG)]) == 0
    out = capsys.readouterr()
    assert "alarm(s)" in out.out and "does not look like" not in out.err


@pytest.mark.parametrize(("plant", "fits"), [("paper-uncoupled", False), ("paper-coupled", True)])
def test_learn_model_checks_its_modes_against_era(tmp_path, capsys, plant, fits):
    rec = _simulate(tmp_path, "nominal.mcap", "--plant", plant, "--duration", "900", "--rate", "20", "--seed", "4")
    capsys.readouterr()
    assert main(["learn", str(rec), "--model", "paper-coupled", "--model-duration", "600",
                 "-o", str(tmp_path / "sig.json")]) == 0
    out = capsys.readouterr()
    line = next(ln for ln in out.out.splitlines() if ln.startswith("model paper-coupled: its modes against"))
    assert line.count(" Hz (") == 3  # each of the model's three modes with the data's and how far off
    if fits:
        assert "does not fit" not in out.err
    else:
        assert "warning: the model paper-coupled does not fit the data: its modes are up to" in out.err
        assert out.err.count("\n") == 1


def test_drifts_at_or_below_minus_100_percent_are_out_of_range():
    assert drift_text(-0.05) == "-5.0%" and drift_text(1.5) == "+150.0%"
    assert drift_text(-1.0) == drift_text(-2.253) == drift_text(float("nan")) == "out of range"
    alarm = {"raised_s": 10.0, "cleared_s": None, "onset_s": None, "statistic": 7150.0,
             "isolation": [{"parameter": "m2", "score": 0.5, "drift": -2.253}],
             "isolation_at_raise": [{"parameter": "m2", "score": 0.4, "drift": -1.9}]}
    text = format_summary({"recording": "r.mcap", "samples": 1, "windows": 1, "alarms": [alarm]})
    assert "m2  drift out of range latest, out of range at raise" in text and "%" not in text.splitlines()[-1]
    assert hypothesis_text(Hypothesis("m2", 0.5, -2.253)) == "m2 out of range (score 0.50)"


def test_the_summary_labels_both_estimates():
    alarm = {"raised_s": 350.8, "cleared_s": 400.0, "onset_s": 305.6, "statistic": 1.77,
             "isolation_at_raise": [{"parameter": "k2", "score": 0.9, "drift": -0.068},
                                    {"parameter": "k1", "score": 0.2, "drift": 0.01}],
             "isolation": [{"parameter": "k2", "score": 0.96, "drift": -0.049},
                           {"parameter": "m3", "score": 0.1, "drift": 0.02}]}
    lines = format_summary({"recording": "r.mcap", "samples": 1, "windows": 1, "alarms": [alarm]}).splitlines()
    assert lines[2].split() == ["k2", "drift", "-4.9%", "latest,", "-6.8%", "at", "raise", "score", "0.96"]
    assert lines[3].split() == ["m3", "drift", "+2.0%", "latest", "score", "0.1"]  # not ranked at the raise


def test_monitor_lines_label_the_event_estimate(capsys):
    from svfdi_stream.commands.monitor import _Printer

    state = SimpleNamespace(t_first_ns=0)
    hyps = (Hypothesis("k2", 0.9, -0.068),)
    text = _Printer(False, True, state)
    text(AlarmEvent("raised", 350_000_000_000, 40, 2.0, 1.0, None, hyps))
    text(AlarmEvent("cleared", 400_000_000_000, 45, 0.5, 1.0, None, (Hypothesis("k2", 0.9, -0.049),)))
    raised, cleared = capsys.readouterr().out.splitlines()
    assert raised.endswith("; at raise: k2 -6.8%") and cleared.endswith("; latest: k2 -4.9%")
    lines = _Printer(True, False, state)
    lines(AlarmEvent("raised", 350_000_000_000, 40, 2.0, 1.0, None, hyps))
    lines(AlarmEvent("cleared", 400_000_000_000, 45, 0.5, 1.0, None, (Hypothesis("k2", 0.9, -0.049),)))
    up, down = (json.loads(ln) for ln in capsys.readouterr().out.splitlines())
    assert up["isolation_at_raise"][0]["drift"] == -0.068 and down["isolation_at_raise"][0]["drift"] == -0.068
    assert down["isolation"][0]["drift"] == -0.049  # the latest, under its own key


def test_alarms_without_a_ranking_say_why(capsys):
    from svfdi_stream.commands.monitor import _Printer

    reason = no_ranking_reason(SimpleNamespace(parameters=()))
    assert "--model" in reason and "--fault-recording" in reason
    assert no_ranking_reason(SimpleNamespace(parameters=("k1",))) is None
    alarm = {"raised_s": 1.0, "cleared_s": None, "onset_s": None, "statistic": 3.0, "isolation": [],
             "isolation_at_raise": []}
    text = format_summary({"recording": "r.mcap", "samples": 1, "windows": 1, "alarms": [alarm]}, no_ranking=reason)
    assert text.splitlines()[-1].strip() == reason
    _Printer(True, False, SimpleNamespace(t_first_ns=0), reason)(AlarmEvent("raised", 10**9, 3, 3.0, 1.0))
    assert json.loads(capsys.readouterr().out)["no_ranking"] == reason


def test_the_fit_warning_counts_only_windows_with_a_statistic():
    """Windows of missing data (NaN statistic) neither dilute the far share nor the geometric mean."""
    import numpy as np

    from svfdi_stream.replay import FAR_RATIO, RunState, fit_warning

    state = RunState()
    nan, far = np.full(90, np.nan), np.full(6, 4 * FAR_RATIO)
    near = np.full(4, 0.5)
    stat = np.concatenate([nan, far, near])
    state.count(SimpleNamespace(statistic=stat, threshold=np.ones_like(stat), t_ns=np.arange(stat.size)))
    assert (state.windows, state.scored_windows, state.far_windows) == (100, 10, 6)
    warning = fit_warning(state)
    assert warning is not None and "on 6 of 10 windows with a statistic" in warning.message
    typical = np.exp((6 * np.log(4 * FAR_RATIO) + 4 * np.log(0.5)) / 10)
    assert f"geometric mean {typical:.3g}x" in warning.message
    state.count(SimpleNamespace(statistic=np.full(3, 0.5), threshold=np.ones(3), t_ns=np.arange(3)))
    assert fit_warning(state) is None  # 6 far of 13 scored: not most of them
