"""Plant presets against the paper's printed numbers, and TOML plant files with their errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from svfdi_stream.cli import main
from svfdi_stream.errors import PlantError
from svfdi_stream.models.plants import get_plant, load_plant_file, observability_matrix

# Table 3 of the paper (upper-half-plane eigenvalues) and Table 2 (cond of O = [C; CA; ...; CA^5]).
TABLE3 = {
    "paper-uncoupled": [-0.0010 + 0.6325j, -0.0100 + 2.4495j, -0.0300 + 3.9999j],
    "paper-coupled": [-0.0019 + 0.8715j, -0.0080 + 2.0974j, -0.0431 + 4.9030j],
}
TABLE2 = {"paper-uncoupled": 249.2320, "paper-coupled": 454.7896}


@pytest.mark.parametrize("name", sorted(TABLE3))
def test_paper_eigenvalues_and_condition_numbers(name):
    plant = get_plant(name)
    lam = plant.modes().eigenvalues
    np.testing.assert_allclose(lam.real, np.real(TABLE3[name]), atol=5e-5)
    np.testing.assert_allclose(lam.imag, np.imag(TABLE3[name]), atol=5e-5)
    ss = plant.state_space()
    assert abs(np.linalg.cond(observability_matrix(ss.A, ss.C)) - TABLE2[name]) < 5e-5


def test_coupled_preset_is_the_printed_A_matrix():
    A = get_plant("paper-coupled").state_space().A
    printed = np.array([
        [-22.0, 6.0, 0.0, -0.08, 0.02, 0.0],
        [6.0, -6.4, 0.4, 0.02, -0.022, 0.002],
        [0.0, 0.4, -0.8, 0.0, 0.002, -0.004],
    ])
    np.testing.assert_allclose(A[3:], printed, atol=1e-12)
    np.testing.assert_array_equal(A[:3], np.hstack([np.zeros((3, 3)), np.eye(3)]))


def test_chain4_modes_span_the_design_band():
    m = get_plant("chain4").modes()
    assert 0.29 < m.frequency_hz[0] < 0.31 and 1.19 < m.frequency_hz[-1] < 1.21
    assert np.all((m.damping_ratio > 0.0019) & (m.damping_ratio < 0.0072))


def test_parameter_drift_changes_only_that_parameter():
    plant = get_plant("paper-coupled")
    v = plant.drifted("k3", -0.05)
    assert v["k3"] == pytest.approx(0.38) and v["k2"] == 6.0
    # k3 acts on two elements (the printed A's K33 = 2 k3)
    K = plant.matrices(v)[2]
    assert K[2, 2] == pytest.approx(2 * 0.38)
    with pytest.raises(PlantError, match="unknown parameter"):
        plant.values({"k9": 1.0})


GOOD = """
name = "rig"
[[mass]]
name = "m1"
value = 2.0
[[mass]]
name = "m2"
value = 1.0
[[spring]]
name = "k1"
value = 100.0
between = ["ground", "m1"]
[[spring]]
name = "k2"
value = 50.0
between = ["m1", "m2"]
[[damper]]
name = "d1"
value = 0.5
between = ["ground", "m1"]
[[sensor]]
mass = "m2"
quantity = "acceleration"
[[sensor]]
mass = "m1"
"""


def test_toml_plant(tmp_path):
    f = tmp_path / "rig.toml"
    f.write_text(GOOD)
    plant = load_plant_file(f)
    assert plant.parameters == ("m1", "m2", "k1", "k2", "d1")
    assert plant.channels == ("ddq2", "q1")
    M, D, K = plant.matrices()
    np.testing.assert_allclose(K, [[150.0, -50.0], [-50.0, 50.0]])
    ss = plant.state_space()
    # acceleration of m2 = (50 q1 - 50 q2) / m2 + u2 / m2
    np.testing.assert_allclose(ss.C[0], [50.0, -50.0, 0.0, 0.0])
    np.testing.assert_allclose(ss.D[0], [0.0, 1.0])


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (("value = 2.0", "value = -2.0"), "mass[0].value"),
        (('name = "m1"\nvalue = 2.0', 'name = "m1"'), "mass[0].value"),
        (('between = ["m1", "m2"]', 'between = ["m1", "m1"]'), "spring[1].between"),
        (('between = ["m1", "m2"]', 'between = ["m1", "m7"]'), "spring[1].between"),
        (('quantity = "acceleration"', 'quantity = "jerk"'), "sensor[0].quantity"),
        (("[[sensor]]\nmass = \"m2\"\nquantity = \"acceleration\"\n[[sensor]]\nmass = \"m1\"\n", ""), "sensor"),
        (('name = "rig"', 'name = "rig"\nwheels = 4'), "wheels"),
    ],
)
def test_toml_errors_name_the_field(tmp_path, edit, field, capsys):
    f = tmp_path / "bad.toml"
    text = GOOD.replace(*edit)
    assert text != GOOD
    f.write_text(text)
    with pytest.raises(PlantError) as info:
        load_plant_file(f)
    assert info.value.field == field and str(f) in str(info.value)
    # the CLI turns it into one line and exit 2
    out = tmp_path / "x.mcap"
    assert main(["simulate", "--plant", str(f), "--duration", "1", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err and "Traceback" not in err


def test_unknown_plant_name():
    with pytest.raises(PlantError, match="unknown plant"):
        get_plant("paper-triple")


def _write(tmp_path, text, name="bad.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_undamped_plant_is_one_line_or_explicitly_allowed(tmp_path, capsys):
    undamped = GOOD.replace('[[damper]]\nname = "d1"\nvalue = 0.5\nbetween = ["ground", "m1"]\n', "")
    assert "damper" not in undamped
    f = _write(tmp_path, undamped)
    with pytest.raises(PlantError, match=r"undamped mode\(s\) at .* Hz.*allow-undamped = true") as info:
        load_plant_file(f)
    assert info.value.field == "damper" and str(f) in str(info.value)
    assert main(["simulate", "--plant", str(f), "--duration", "1", "-o", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "LinAlgError" not in err

    allowed = _write(tmp_path, 'allow-undamped = true\n' + undamped, "allowed.toml")
    plant = load_plant_file(allowed)
    assert np.all(plant.modes().damping_ratio < 1e-9)
    # ambient forces on an undamped plant have no stationary state: refused with the way out, impulses run
    assert main(["simulate", "--plant", str(allowed), "--duration", "1", "-o", str(tmp_path / "a.mcap")]) == 2
    assert "--excitation impulse" in capsys.readouterr().err
    assert main(["simulate", "--plant", str(allowed), "--duration", "5", "--excitation", "impulse",
                 "-o", str(tmp_path / "i.mcap")]) == 0


@pytest.mark.parametrize(
    ("edit", "field", "hint"),
    [
        (('quantity = "acceleration"', 'type = "acceleration"'), "sensor[0].type", "did you mean 'quantity'"),
        (('name = "m2"\nvalue = 1.0', 'name = "m2"\nvalue = 1.0\nvalu = 3.0'), "mass[1].valu", "did you mean 'value'"),
        (('between = ["m1", "m2"]', 'between = ["m1", "m2"]\nnodes = ["m1", "m2"]'), "spring[1].nodes",
         "did you mean 'between'"),
        (('name = "rig"', 'name = "rig"\n[excitation]\nmass = ["m1"]'), "excitation.mass", "did you mean 'masses'"),
        (('name = "rig"', 'name = "rig"\nallow_undamped = true'), "allow_undamped", "did you mean 'allow-undamped'"),
    ],
)
def test_unknown_keys_anywhere_are_refused_with_a_guess(tmp_path, edit, field, hint):
    text = GOOD.replace(*edit)
    assert text != GOOD
    with pytest.raises(PlantError) as info:
        load_plant_file(_write(tmp_path, text))
    assert info.value.field == field and hint in str(info.value)


def test_duplicate_sensor_names_both_tables_and_the_file(tmp_path, capsys):
    f = _write(tmp_path, GOOD + '[[sensor]]\nmass = "m2"\nquantity = "velocity"\n[[sensor]]\nmass = "m1"\n')
    with pytest.raises(PlantError) as info:
        load_plant_file(f)
    msg = str(info.value)
    assert info.value.field == "sensor[3]" and str(f) in msg
    assert "[[sensor]] 4 measures the position of m1, as [[sensor]] 2 (sensor[1]) already does" in msg
    assert main(["plant", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[[sensor]] 4" in err and str(f) in err


EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples" / "plants").glob("*.toml"))


def test_example_plants_are_shipped_and_commented():
    assert {p.name for p in EXAMPLES} >= {"two-mass-rig.toml", "chain.toml"}
    for p in EXAMPLES:
        assert sum(ln.lstrip().startswith("#") for ln in p.read_text().splitlines()) >= 5, p


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_plant_parses_describes_and_simulates(path, tmp_path, capsys):
    plant = load_plant_file(path)
    modes = plant.modes()
    assert np.all(modes.damping_ratio > 0) and len(modes.frequency_hz) == plant.n
    assert main(["plant", str(path)]) == 0
    out = capsys.readouterr().out
    for f in modes.frequency_hz:
        assert f"{f:.4g}" in out  # every mode in the printed table
    for c in plant.channels:
        assert c in out
    assert main(["plant", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose([m["frequency_hz"] for m in d["modes"]], modes.frequency_hz)
    assert [c["channel"] for c in d["channels"]] == list(plant.channels)
    out_file = tmp_path / "x.mcap"
    assert main(["simulate", "--plant", str(path), "--duration", "30", "--json", "-o", str(out_file)]) == 0
    assert json.loads(capsys.readouterr().out)["channels"] == list(plant.channels)


def test_two_mass_rig_measures_accelerations():
    plant = load_plant_file(next(p for p in EXAMPLES if p.name == "two-mass-rig.toml"))
    assert plant.channels == ("ddq1", "ddq2") and plant.state_space().D.any()  # force feedthrough
