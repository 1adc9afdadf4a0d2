"""The 64-entry parameter table: names, defaults (facts §5.4), bounds, unpack, save/load checks."""
from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neuromech import wparams as wp

@pytest.fixture(autouse=True)
def _strict_rank_promotion():
    """STYLE rule 19: silent broadcasting raises inside these tests."""
    with jax.numpy_rank_promotion("raise"):
        yield


DEG = math.pi / 180
DOCS = Path(__file__).resolve().parents[1] / "docs" / "w_table.md"


def test_table_has_64_unique_python_identifier_names():
    assert wp.N_W == 64 and len(wp.TABLE) == 64 and len(wp.NAMES) == 64
    assert len(set(wp.NAMES)) == 64
    assert all(n.isidentifier() for n in wp.NAMES)
    # facts §5.4 order: first, the M3/M4 boundary, supraspinal block, prestims, last
    assert wp.NAMES[0] == "G_GLU_st" and wp.NAMES[13] == "k_GLU_HAM" and wp.NAMES[14] == "g_GLUc_HFL"
    assert wp.NAMES[38:45] == ("l_clr", "alpha_0", "C_d", "C_v", "d_alpha", "T_st", "T_sw")
    assert wp.NAMES[45] == "pre_st_HFL" and wp.NAMES[53] == "pre_st_TA"
    assert wp.NAMES[54] == "pre_sw_HFL" and wp.NAMES[62] == "pre_sw_TA"
    assert wp.NAMES[63] == "theta_ref"


def test_defaults_within_bounds_and_log_entries_have_positive_lower_bound():
    d, lo, hi, lg = wp.defaults(), wp.lower(), wp.upper(), wp.is_log()
    assert d.shape == lo.shape == hi.shape == lg.shape == (64,)
    assert np.all(lo < hi) and np.all(lo <= d) and np.all(d <= hi)
    assert np.all(lo[lg] > 0)
    assert np.all(np.isfinite(d))


def test_defaults_match_facts_5_4_in_si_units():
    d = dict(zip(wp.NAMES, wp.defaults()))
    assert d["G_GLU_st"] == 1.0 and d["G_VAS_st"] == 1.2 and d["G_GAS_st"] == 1.22  # per F/F_max
    assert d["loff_TA_st"] == pytest.approx(0.636, abs=5e-4)
    assert d["G_RF_HFL"] == pytest.approx(4.167, abs=5e-4)
    assert d["G_HAM_GLU"] == pytest.approx(1.528, abs=1e-3)
    assert d["Gv_RF_BFSH"] == pytest.approx(1.333, abs=5e-4)
    assert d["Gv_VAS_RF"] == pytest.approx(0.343, abs=5e-4)
    assert d["Gv_BFSH"] == pytest.approx(10.42, abs=5e-3)
    assert d["G_HAM_sw"] == pytest.approx(6.114, abs=1e-3)
    assert d["l_clr"] == 0.85
    assert d["alpha_0"] == pytest.approx(70 * DEG, abs=1e-12)        # radians inside
    assert d["C_d"] == pytest.approx(0.0873, abs=5e-5) and d["C_v"] == pytest.approx(0.0873, abs=5e-5)
    assert d["d_alpha"] == pytest.approx(12 * DEG, abs=1e-12)
    assert d["theta_ref"] == pytest.approx(1 * DEG, abs=1e-12)
    st = [d[f"pre_st_{m}"] for m in ("HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")]
    sw = [d[f"pre_sw_{m}"] for m in ("HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")]
    assert st == [0.05, 0.05, 0.05, 0.01, 0.08, 0.02, 0.01, 0.01, 0.01]
    assert sw == [0.01] * 5 + [0.02] + [0.01] * 3


def test_chosen_bounds_alpha0_theta_ref_prestim_and_log_gains():
    t = {e.name: e for e in wp.TABLE}
    assert (t["alpha_0"].lo, t["alpha_0"].hi) == pytest.approx((50 * DEG, 90 * DEG))
    assert (t["theta_ref"].lo, t["theta_ref"].hi) == pytest.approx((-10 * DEG, 30 * DEG))
    assert (t["pre_st_VAS"].lo, t["pre_st_VAS"].hi, t["pre_st_VAS"].log) == (0.01, 0.5, False)
    assert t["G_VAS_st"].log and (t["G_VAS_st"].lo, t["G_VAS_st"].hi) == pytest.approx((0.12, 12.0))


def test_unpack_gives_each_name_its_own_entry_and_pack_inverts_it():
    w = jnp.arange(64, dtype=jnp.float32) * 0.5
    p = wp.unpack(w)
    for i, n in enumerate(wp.NAMES):
        assert float(getattr(p, n)) == 0.5 * i, n
    np.testing.assert_array_equal(np.asarray(wp.pack(p)), np.asarray(w))
    # W is a pytree: jit and vmap see 64 leaves
    assert len(jax.tree.leaves(p)) == 64
    got = jax.jit(jax.vmap(lambda x: wp.unpack(x).alpha_0))(jnp.stack([w, w + 1]))
    np.testing.assert_array_equal(np.asarray(got), [0.5 * 39, 0.5 * 39 + 1])
    with pytest.raises(ValueError, match=r"shape \(64,\)"):
        wp.unpack(jnp.zeros(63))


def test_save_load_round_trip_is_exact_and_writes_units_and_meta(tmp_path):
    rng = np.random.default_rng(0)
    lo, hi = wp.lower(), wp.upper()
    w = lo + (hi - lo) * rng.random(64)
    f = tmp_path / "sub" / "best.json"
    wp.save(f, w, meta={"gen": 12, "cost": 3.5})
    np.testing.assert_array_equal(wp.load(f), w)
    doc = json.loads(f.read_text())
    assert doc["meta"] == {"gen": 12, "cost": 3.5}
    assert doc["units"]["alpha_0"] == "rad" and doc["units"]["l_clr"] == "m"
    assert list(doc["w"]) == list(wp.NAMES)
    assert [p.name for p in f.parent.iterdir()] == ["best.json"]  # no temp file left behind


def test_float32_w_clipped_to_its_bounds_still_loads(tmp_path):
    w32 = np.clip(wp.defaults(), wp.lower(), wp.upper()).astype(np.float32)
    w32[wp.INDEX["pre_st_RF"]] = np.float32(0.01)   # float32(0.01) < 0.01 in float64
    f = tmp_path / "w32.json"
    wp.save(f, w32)
    np.testing.assert_array_equal(wp.load(f), w32.astype(np.float64))


def _write(path: Path, w: dict) -> Path:
    path.write_text(json.dumps({"w": w}))
    return path


def test_load_rejects_unknown_name_naming_file_and_name(tmp_path):
    w = dict(zip(wp.NAMES, wp.defaults()))
    w["G_FOO"] = 1.0
    f = _write(tmp_path / "unknown.json", w)
    with pytest.raises(ValueError) as e:
        wp.load(f)
    assert str(f) in str(e.value) and "G_FOO" in str(e.value) and "unknown" in str(e.value)


def test_load_rejects_missing_name_naming_file_and_name(tmp_path):
    w = dict(zip(wp.NAMES, wp.defaults()))
    del w["T_sw"]
    f = _write(tmp_path / "missing.json", w)
    with pytest.raises(ValueError) as e:
        wp.load(f)
    assert str(f) in str(e.value) and "T_sw" in str(e.value) and "missing" in str(e.value)


def test_load_rejects_out_of_range_value_naming_file_name_value_and_range(tmp_path):
    w = dict(zip(wp.NAMES, wp.defaults()))
    w["alpha_0"] = 2.0  # rad, above 90 deg
    f = _write(tmp_path / "range.json", w)
    with pytest.raises(ValueError) as e:
        wp.load(f)
    msg = str(e.value)
    assert str(f) in msg and "alpha_0" in msg and "2.0" in msg
    assert f"[{50 * DEG:.6g}, {90 * DEG:.6g}] rad" in msg


def test_load_rejects_non_finite_and_non_numeric_values(tmp_path):
    for bad in (float("nan"), float("inf"), "0.5", True, None):
        w = dict(zip(wp.NAMES, wp.defaults()))
        w["kp_HFL"] = bad
        f = _write(tmp_path / "bad.json", w)
        with pytest.raises(ValueError, match=r"kp_HFL .* is not a finite number; allowed range \[0\.1, 10\]"):
            wp.load(f)


def test_load_rejects_wrong_units_and_unknown_top_level_keys(tmp_path):
    w = dict(zip(wp.NAMES, wp.defaults()))
    f = tmp_path / "units.json"
    f.write_text(json.dumps({"w": w, "units": {"alpha_0": "deg"}}))
    with pytest.raises(ValueError, match=r"units\.alpha_0 = 'deg', expected 'rad'"):
        wp.load(f)
    f.write_text(json.dumps({"w": w, "extra": 1}))
    with pytest.raises(ValueError, match=r"unknown top-level key\(s\) \['extra'\]"):
        wp.load(f)


def test_save_rejects_out_of_range_and_keeps_the_old_file(tmp_path):
    f = tmp_path / "keep.json"
    wp.save(f, wp.defaults())
    before = f.read_text()
    w = wp.defaults()
    w[wp.INDEX["S_thr"]] = 5.0
    with pytest.raises(ValueError, match=r"S_thr = 5\.0 is outside the allowed range \[0\.1, 1\]"):
        wp.save(f, w)
    assert f.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.json"]


def test_docs_w_table_is_regenerated_from_the_table():
    assert DOCS.read_text() == wp.markdown_table(), "run: python -m neuromech.wparams"
    assert wp.markdown_table().count("\n| ") == 64 + 1  # header + one row per entry
