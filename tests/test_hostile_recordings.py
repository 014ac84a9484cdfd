"""Never a traceback from data: learn, replay, identify and monitor on hostile but valid recordings.

Hypothesis draws small recordings a real logger could make: short, gappy (dropped samples and long
gaps), constant channels, one channel, huge or tiny scales, mixed units, integer-valued sensors, rates
from 0.1 Hz to 10 kHz, batch or ROS 2 encodings. Every command must either give a result (exit 0) or a
one-line error naming the file or the field (exit 2); any other exception fails the test with its
traceback.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from svfdi_stream.cli import main
from svfdi_stream.io.writer import write_recording


@st.composite
def recordings(draw):
    p = draw(st.integers(1, 4))
    n = draw(st.integers(1, 260))
    rate = draw(st.sampled_from([0.1, 1.0, 10.0, 100.0, 10_000.0]))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    kinds = draw(st.lists(st.sampled_from(["noise", "walk", "constant", "integer", "oscillation"]),
                          min_size=p, max_size=p))
    cols = []
    for kind in kinds:
        scale = 10.0 ** draw(st.floats(-9, 9))
        offset = draw(st.sampled_from([0.0, 1.0, -300.0, 1e6])) * scale
        if kind == "constant":
            c = np.full(n, offset)
        elif kind == "walk":
            c = offset + scale * np.cumsum(rng.standard_normal(n))
        elif kind == "oscillation":
            c = offset + scale * np.sin(0.3 * np.arange(n)) + 0.01 * scale * rng.standard_normal(n)
        else:
            c = offset + scale * rng.standard_normal(n)
        if kind == "integer":
            c = np.round(c / scale) * 1.0
        cols.append(c)
    y = np.column_stack(cols)
    period = int(round(1e9 / rate))
    t = np.arange(n, dtype=np.int64) * period
    keep = rng.random(n) >= draw(st.sampled_from([0.0, 0.05, 0.3]))
    keep[0] = True
    if draw(st.booleans()) and n > 20:
        a = int(rng.integers(1, n - 10))
        keep[a:a + int(rng.integers(3, 10))] = False
    encoding = draw(st.sampled_from(["batch", "ros2-array"]))
    return t[keep], y[keep], [f"ch{i}" for i in range(p)], encoding


def _run(argv: list[str], capsys, names: tuple[str, ...]) -> int:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code in (0, 2), (argv, code, err)
    if code == 2:
        lines = err.splitlines()
        assert len(lines) == 1, err
        assert any(n in lines[0] for n in names) or "field" in lines[0], lines[0]
    return code


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(recordings())
def test_commands_give_a_result_or_one_line(capsys, rec):
    t, y, names, encoding = rec
    with tempfile.TemporaryDirectory() as d:
        path, sig = str(Path(d) / "rec.mcap"), str(Path(d) / "sig.json")
        write_recording(path, t, y, names, encoding=encoding)
        _run(["identify", path, "--json"], capsys, (path,))
        if _run(["learn", path, "-o", sig], capsys, (path,)) == 0:
            _run(["replay", path, "--signature", sig, "--json"], capsys, (path, sig))
            _run(["monitor", path, "--signature", sig, "--json"], capsys, (path, sig))


def test_simulate_at_a_gigahertz_is_one_line(tmp_path, capsys):
    out = str(tmp_path / "x.mcap")
    for rate in ("1e9", "1e12"):
        assert main(["simulate", "--plant", "chain4", "--rate", rate, "-o", out]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--rate" in err[0]
