"""The paper's tables: printed values typed from the paper, the Table 4 recipe, Tables 5-6 and isolability."""

from __future__ import annotations

import json

import numpy as np
import pytest

from svfdi_stream.models import paper
from svfdi_stream.cli import main
from svfdi_stream.models.plants import get_plant

# Typed from the paper (Tables 2, 3 and 4), independently of svfdi_stream.models.paper's own copy.
PRINTED_T2 = {"paper-uncoupled": 249.2320, "paper-coupled": 454.7896}
PRINTED_T3 = {
    "paper-uncoupled": [(-0.0300, 3.9999), (-0.0300, -3.9999), (-0.0100, 2.4495), (-0.0100, -2.4495),
                        (-0.0010, 0.6325), (-0.0010, -0.6325)],
    "paper-coupled": [(-0.0431, 4.9030), (-0.0431, -4.9030), (-0.0080, 2.0974), (-0.0080, -2.0974),
                      (-0.0019, 0.8715), (-0.0019, -0.8715)],
}
PRINTED_T4 = {"paper-uncoupled": [56.4659, 51.7111, 0.1352, 0.0, 0.0, 0.0],
              "paper-coupled": [46.4186, 39.5797, 24.5874, 24.1515, 10.6838, 6.9848]}


@pytest.fixture(scope="module")
def t23():
    return {t["table"]: t for t in paper.tables_2_3()}


def test_table2_condition_numbers_to_4_decimals(t23):
    rows = {r["label"].split()[0]: r for r in t23["2"]["rows"]}
    for name, printed in PRINTED_T2.items():
        assert round(rows[name]["computed"], 4) == printed
        assert rows[name]["printed"] == printed and rows[name]["abs_err"] < 5e-5
    assert t23["2"]["match"]


def test_table3_eigenvalues_to_4_decimals(t23):
    rows = t23["3"]["rows"]
    assert len(rows) == 12 and t23["3"]["match"]
    for name, printed in PRINTED_T3.items():
        mine = [r for r in rows if r["label"].startswith(name + " ")]
        for r, (re, im) in zip(mine, printed, strict=True):
            assert r["printed"] == [re, im]
            assert round(r["computed"][0], 4) == re and round(r["computed"][1], 4) == im, r


def test_table4_by_its_recipe():
    t4 = paper.table_4()
    assert t4["match"] and "q1" in t4["recipe"] and "0.01" in t4["recipe"]
    for name, printed in PRINTED_T4.items():
        s = paper.table4_sigma(get_plant(name))
        np.testing.assert_allclose(s[:6][np.array(printed) > 0], np.array(printed)[np.array(printed) > 0], atol=1e-3)
        if name == "paper-uncoupled":
            assert np.all(s[3:6] < 1e-6)
    # the recipe's values to more digits (PAPER_NOTES): coupled σ1..σ6, uncoupled σ1..σ3
    np.testing.assert_allclose(paper.table4_sigma(get_plant("paper-coupled"))[:6],
                               [46.41860, 39.57977, 24.58740, 24.15153, 10.68384, 6.98483], atol=1e-5)
    np.testing.assert_allclose(paper.table4_sigma(get_plant("paper-uncoupled"))[:3],
                               [56.46510, 51.71037, 0.13516], atol=1e-5)


@pytest.mark.parametrize("name", paper.PLANTS)
@pytest.mark.parametrize("outputs", [(0,), (0, 1, 2)])
def test_fast_sigma_equals_the_explicit_svd(name, outputs):
    plant = get_plant(name)
    values = plant.drifted("k2", 0.07)
    exact = paper.table4_sigma(plant, values, outputs)[:7]
    fast = paper.fast_sigma(plant, values, outputs, rank=7)
    np.testing.assert_allclose(fast, exact, rtol=1e-10, atol=1e-12 * exact[0])


def test_subspace_iteration_matches_full_svd_on_a_noisy_hankel():
    plant = get_plant("paper-coupled")
    Y = paper.markov_sequence(plant)
    H0 = paper.recipe_hankel(Y)
    noise = np.random.default_rng(3).standard_normal(Y.shape) * 0.01 * np.sqrt(np.mean(Y**2))
    H = H0 + paper.recipe_hankel(noise)
    V = np.linalg.svd(H0)[2][:10].T
    np.testing.assert_allclose(paper.top_sigma(H, V, 6), np.linalg.svd(H, compute_uv=False)[:6], rtol=1e-10)


def test_printed_table6_is_printed_table5_at_a_threshold_and_the_search_finds_it():
    both5 = np.vstack([paper.TABLE5[n] for n in paper.PLANTS])
    both6 = np.vstack([paper.TABLE6[n] for n in paper.PLANTS])
    lo, hi = paper.threshold_interval(both5, both6)
    # the largest unmarked cell is coupled k1/SV5 = 0.9313, the smallest marked one coupled k3/SV6 = 0.9540
    assert (lo, hi) == (0.9313, 0.9540)
    np.testing.assert_array_equal(both5 >= 0.95, both6.astype(bool))
    uncoupled = paper.threshold_interval(paper.TABLE5["paper-uncoupled"], paper.TABLE6["paper-uncoupled"])
    assert uncoupled == (0.9014, 0.9599)
    # typing spot checks against the paper
    assert paper.TABLE5["paper-coupled"][8] == [0.9978, 1, 0, 0.9978, 0.9762, 0.9540]
    assert paper.TABLE5["paper-uncoupled"][5] == [0.0295, 0.0295, 0.0295, 1, 0, 0.7824]
    t6 = paper.TABLE6["paper-uncoupled"]
    assert t6[1] == t6[4] == t6[7] == [1, 1, 1, 0, 0, 0]  # d1, d2, d3
    # what the binary table cannot isolate
    assert paper.binary_twins(paper.TABLE6["paper-uncoupled"]) == [("d1", "d2"), ("d1", "d3"), ("d2", "d3")]
    assert paper.binary_twins(paper.TABLE6["paper-coupled"]) == [("k2", "d3")]
    # no threshold separates a marked cell below an unmarked one
    assert paper.threshold_interval([[0.2, 0.8]], [[1, 0]]) is None
    t, agree = paper.best_threshold([[0.2, 0.8, 0.9]], [[1, 0, 1]])
    assert agree == pytest.approx(2 / 3)


def test_tables_5_6_structure():
    t5, t6 = paper.tables_5_6()
    assert t5["table"] == "5" and t6["table"] == "6" and len(t5["rows"]) == len(t6["rows"]) == 18
    for r5, r6 in zip(t5["rows"], t6["rows"], strict=True):
        c = np.array(r5["computed"])
        assert c.shape == (6,) and len(r5["printed"]) == 6
        np.testing.assert_allclose(r5["abs_err"], np.abs(c - r5["printed"]), atol=1e-4)
        if r5.get("invisible"):
            assert np.all(c == 0) and r6["computed"] == [0] * 6
        else:
            assert c.min() == 0 and c.max() == 1  # min-max normalised per row
            assert r6["computed"] == [int(v >= 0.95) for v in c]
    # Example I through q1: masses 2 and 3 move no singular value
    assert t5["closeness"]["paper-uncoupled"]["invisible_parameters"] == ["m2", "d2", "k2", "m3", "d3", "k3"]
    assert t5["closeness"]["paper-coupled"]["invisible_parameters"] == []
    assert t6["reproduces_printed"] and t6["printed_threshold_interval"]["both"] == [0.9313, 0.954]
    # the generated coupled d3 row is close to the printed one
    d3 = next(r for r in t5["rows"] if r["label"] == "paper-coupled d3")
    assert max(d3["abs_err"]) < 0.01


def test_isolability_geometry_on_known_directions():
    S = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1e-9], [0.0, 0.0]])
    iso = paper.isolability(S, np.eye(2), z=3.0)
    assert iso["angle_deg"][0, 1] == pytest.approx(90.0)
    assert iso["angle_deg"][0, 2] == pytest.approx(0.0, abs=1e-4)
    assert iso["detect"][1] == pytest.approx(1.5) and np.isinf(iso["detect"][3])
    assert iso["isolate"][0, 1] == pytest.approx(3.0) and iso["isolate"][0, 2] > 1e6
    assert iso["isolate"][0, 3] == pytest.approx(3.0) and np.isinf(iso["isolate"][3, 0])
    # a correlated noise metric changes the angle: along the noise's long axis a shift counts less
    cov = np.array([[1.0, 0.9], [0.9, 1.0]])
    iso = paper.isolability(np.array([[1.0, 0.0], [0.0, 1.0]]), cov)
    assert iso["angle_deg"][0, 1] < 60


def test_d1_d2_d3_isolability_example_one():
    plant = get_plant("paper-uncoupled")
    S1 = paper.sensitivity(plant, (0,))
    idx = {p: i for i, p in enumerate(paper.PARAMETERS)}
    assert np.all(S1[[idx["d2"], idx["d3"]]] == 0) and np.abs(S1[idx["d1"], :2]).min() > 0
    ns = paper.sigma_noise(plant, (0, 1, 2), runs=60, seed=1)
    assert ns.used == 6 and np.all(np.diag(ns.cov) > 0)
    # the simulated covariance agrees with the first-order one (std within the sampling error of 60 runs)
    np.testing.assert_allclose(np.sqrt(np.diag(ns.cov)), np.sqrt(np.diag(ns.cov_first_order)), rtol=0.3)
    iso = paper.isolability(paper.sensitivity(plant, (0, 1, 2)), ns.cov)
    d = [idx["d1"], idx["d2"], idx["d3"]]
    ang = iso["angle_deg"][np.ix_(d, d)]
    assert ang[0, 1] > 60 and ang[0, 2] > 60 and ang[1, 2] > 60
    det = iso["detect"][d]
    assert det[0] < det[1] < det[2]  # d3, the least damped mode's damper, needs the largest drift


@pytest.fixture(scope="module")
def paper_json():
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["paper", "--json", "--runs", "20"]) == 0
    return json.loads(buf.getvalue())


def test_paper_command_json(paper_json):
    doc = paper_json
    tables = {t["table"]: t for t in doc["tables"]}
    assert set(tables) == {"2", "3", "4", "5", "6", "isolability"}
    for t in doc["tables"]:
        for r in t["rows"]:
            assert {"label", "printed", "computed", "abs_err"} <= set(r)
    assert tables["2"]["match"] and tables["3"]["match"] and tables["4"]["match"]
    assert tables["3"]["rows"][0]["printed"] == [-0.03, 3.9999]
    assert any("K33 = 2 k3" in n for n in doc["notes"])
    # wide downward drifts come closer to the printed Table 5 than the local ±10 % design, yet not to it
    wide = tables["5"]["other_designs"]["-95 %..-1 % (10 points)"]["paper-coupled"]
    assert wide["mean_abs_err"] < 0.5 * tables["5"]["closeness"]["paper-coupled"]["mean_abs_err"]
    assert wide["max_abs_err"] > 0.1 and "d3" in wide["rows_within_0.01"]
    configs = {(c["plant"], c["outputs"]): c for c in tables["isolability"]["configs"]}
    assert len(configs) == 4
    assert configs["paper-uncoupled", "q1"]["invisible"] == ["m2", "d2", "k2", "m3", "d3", "k3"]
    assert configs["paper-uncoupled", "q1"]["sigma_used"] == 2  # σ3 (0.135) sits at the 40 dB noise floor
    # Example II's d1 and d2 point almost the same way (~10-15°): the monitor's |cos| > 0.9 rule flags them
    assert ["d1", "d2"] in configs["paper-coupled", "q1"]["cos_above_0.9"]
    assert not any("d3" in pq for pq in configs["paper-uncoupled", "q1-q3"]["cos_above_0.9"])
    labels = [r["label"] for r in tables["isolability"]["rows"]]
    assert "paper-coupled q1-q3 k2~d3" in labels and "paper-uncoupled q1-q3 d2~d3" in labels
    assert tables["6"]["identical_rows"]["paper-coupled"]["printed"] == [["k2", "d3"]]


def test_paper_command_text(paper_json, capsys):
    from svfdi_stream.commands.paper import format_text

    text = format_text(paper_json)
    assert "K33 = 2 k3, D33 = 2 d3" in text.splitlines()[0]
    assert "Table 2:" in text and "[matches]" in text and "DIFFERS" not in text
    assert "paper-coupled σ6" in text and "6.984834" in text
    assert "paper-uncoupled (0.9014, 0.9599]" in text and "0.95 does" in text
    assert "moving no σ: m2, d2, k2, m3, d3, k3" in text
    assert main(["paper", "--runs", "5"]) == 2
    assert "--runs" in capsys.readouterr().err
