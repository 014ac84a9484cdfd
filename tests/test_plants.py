"""Plant presets against the paper's printed numbers, and TOML plant files with their errors."""

from __future__ import annotations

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
