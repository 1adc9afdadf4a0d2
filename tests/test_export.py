"""`neuromech export`: every file read back (ezc3d for the C3D, a small reader for OpenSim's .mot/.sto/.trc)
and compared with the recorded trajectory: values, units, frame rate, the force per foot and its centre
of pressure. One short real recording (0.8 s: a stance of each foot after the mid-flight start) of the
committed 3 m/s seed gait serves every test; the CLI test records it once more (the compile is cached)."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

# one worker runs this module: its module-scoped fixture is built once, not once per xdist worker
pytestmark = pytest.mark.xdist_group("export")

ROOT = Path(__file__).resolve().parent.parent
T_SIM = 0.8  # s
STRIDE = 10  # 200 Hz at dt = 0.5 ms
RATE = 1.0 / (STRIDE * 5e-4)
F32 = dict(rtol=1e-5, atol=1e-5)  # the recording is float32; the files keep 8 significant digits
MM = 1e3


def make_result(tmp: Path) -> Path:
    """A result folder of the smoke config whose best is the committed 3 m/s running gait."""
    from experiments.configs import config
    from neuromech import wparams

    res = tmp / "res"
    res.mkdir()
    cfg = config.load("smoke")
    (res / "config.resolved.json").write_text(cfg.model_dump_json(indent=2))
    w = wparams.load(ROOT / "experiments" / "seeds" / "w_3ms_rough_coarse_plant.json")
    wparams.save(res / "best_w.json", w, meta={"v_tgt": 3.0})
    return res


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """(trajectory, motion, folder with both formats written from it)."""
    from experiments.beyond import export
    from neuromech.body import DEFAULT

    res = make_result(tmp_path_factory.mktemp("export"))
    req = export.request(res, t_sim=T_SIM)
    traj = export.record(req, STRIDE)
    mo = export.motion(traj, DEFAULT.seg, STRIDE * req.res.cfg.dt)
    out = res / "files"
    out.mkdir()
    export.write_c3d(out / "run.c3d", mo)
    export.write_opensim(out, "run", mo)
    return traj, mo, out


def read_storage(path: Path) -> tuple[dict, dict]:
    """An OpenSim .mot/.sto: (header key=value pairs, {column: (n,) values})."""
    lines = path.read_text().splitlines()
    end = lines.index("endheader")
    head = dict(ln.split("=", 1) for ln in lines[1:end] if "=" in ln)
    names = lines[end + 1].split("\t")
    data = np.array([[float(v) for v in ln.split("\t")] for ln in lines[end + 2:]])
    assert data.shape == (int(head["nRows"]), int(head["nColumns"])) == (len(data), len(names))
    return head, dict(zip(names, data.T))


def test_the_recording_touches_down_with_both_feet(recorded):
    traj, mo, _ = recorded
    assert len(mo.t) == round(T_SIM * RATE) and not traj.done.any()
    for k in range(2):
        assert (traj.grf[:, k, 1] > 500).sum() >= 5, f"foot {k} never carries weight: nothing to compare"


def test_centre_of_pressure_leaves_no_moment_of_the_heel_and_ball_forces():
    from experiments.beyond.export import centre_of_pressure
    p = np.array([[[0.0, 0.01], [0.2, -0.01]], [[1.0, 0.3], [1.2, 0.3]]])  # (leg, [heel, ball], [x, z]) m
    f = np.array([[[30.0, 300.0], [-10.0, 100.0]], [[0.0, 0.0], [0.0, 0.5]]])  # [F_t, F_n] N; left unloaded
    cop, force = centre_of_pressure(p, f)
    np.testing.assert_allclose(force, [[20.0, 400.0], [0.0, 0.5]])
    z = (300 * 0.01 + 100 * -0.01) / 400
    assert cop[0, 1] == pytest.approx(z)
    moment = sum((p[0, i, 0] - cop[0, 0]) * f[0, i, 1] - (p[0, i, 1] - cop[0, 1]) * f[0, i, 0] for i in range(2))
    assert moment == pytest.approx(0.0, abs=1e-12)
    assert cop[0, 0] != pytest.approx(0.05)  # not the plain load-weighted x: the heights and F_t count
    np.testing.assert_allclose(cop[1], [1.1, 0.3])  # an unloaded foot: its heel-ball midpoint


def test_c3d_reads_back_with_markers_angles_forces_cop_and_activations(recorded):
    import ezc3d

    traj, mo, out = recorded
    from experiments.beyond.export import ANGLE_LABELS, MARKERS

    c = ezc3d.c3d(str(out / "run.c3d"), extract_forceplat_data=True)
    par = c["parameters"]
    assert par["POINT"]["RATE"]["value"][0] == pytest.approx(RATE) and par["POINT"]["UNITS"]["value"] == ["mm"]
    assert par["ANALOG"]["RATE"]["value"][0] == pytest.approx(RATE)
    assert par["POINT"]["LABELS"]["value"] == list(MARKERS + ANGLE_LABELS)
    assert par["POINT"]["ANGLES"]["value"] == list(ANGLE_LABELS) and par["POINT"]["ANGLE_UNITS"]["value"] == ["deg"]
    pts = c["data"]["points"]  # (4, n_points, n)
    n = len(traj.t)
    assert pts.shape == (4, len(MARKERS) + len(ANGLE_LABELS), n) and c["header"]["points"]["frame_rate"] == RATE
    m = {name: pts[:3, i].T / MM for i, name in enumerate(MARKERS)}  # (n, 3) m
    np.testing.assert_allclose(m["R_HIP"][:, [0, 2]], traj.qpos[:, 0:2], **F32)
    np.testing.assert_allclose(m["L_HIP"][:, 1], 0.1)
    np.testing.assert_allclose(m["R_HEEL"][:, 1], -0.1)
    for s in "RL":  # the segments keep their lengths (m): thigh and shank 0.46, ankle to heel and ball
        np.testing.assert_allclose(np.linalg.norm(m[f"{s}_KNEE"] - m[f"{s}_HIP"], axis=1), 0.46, atol=1e-4)
        np.testing.assert_allclose(np.linalg.norm(m[f"{s}_ANKLE"] - m[f"{s}_KNEE"], axis=1), 0.46, atol=1e-4)
        np.testing.assert_allclose(np.linalg.norm(m[f"{s}_BALL"] - m[f"{s}_HEEL"], axis=1), 0.20, atol=1e-4)
    # sagittal angles, degrees, Plug-in Gait's signs: hip flexion = -q_hip, knee flexion = q_knee
    ang = {name: pts[0, len(MARKERS) + i] for i, name in enumerate(ANGLE_LABELS)}
    np.testing.assert_allclose(ang["RHipAngles"], -np.degrees(traj.qpos[:, 3]), rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(ang["LKneeAngles"], np.degrees(traj.qpos[:, 7]), rtol=1e-5, atol=1e-3)
    # the force plates, as a reader computes them: the force per foot and where its line meets the floor
    plates = c["data"]["platform"]
    assert len(plates) == 2 and plates[0]["unit_force"] == "N" and plates[0]["unit_position"] == "mm"
    for k, s in enumerate("RL"):
        F = plates[k]["force"].T  # (n, 3) N
        np.testing.assert_allclose(F[:, 0], traj.grf[:, k, 0], rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(F[:, 2], traj.grf[:, k, 1], rtol=1e-5, atol=1e-3)
        assert np.all(F[:, 1] == 0.0)
        on = traj.grf[:, k, 1] > 50.0
        fp = traj.grf_pts[:, k]  # (n, [heel, ball], [F_t, F_n])
        x = np.stack([m[f"{s}_HEEL"][:, 0], m[f"{s}_BALL"][:, 0]], 1)
        z = np.stack([m[f"{s}_HEEL"][:, 2], m[f"{s}_BALL"][:, 2]], 1)
        with np.errstate(invalid="ignore", divide="ignore"):  # unloaded samples: not compared
            x_floor = np.sum(x * fp[..., 1] - z * fp[..., 0], 1) / np.sum(fp[..., 1], 1)  # moment balance at z = 0
        cop = plates[k]["center_of_pressure"].T / MM
        np.testing.assert_allclose(cop[on, 0], x_floor[on], atol=1e-4)
        np.testing.assert_allclose(cop[on, 1], -0.1 if s == "R" else 0.1, atol=1e-9)
        assert np.all(np.abs(cop[on, 0] - x[on].mean(1)) < 0.15)  # under the foot
        np.testing.assert_allclose(plates[k]["Tz"][:, on], 0.0, atol=1e-3)  # no free moment (N mm)
    labels = par["ANALOG"]["LABELS"]["value"]
    an = c["data"]["analogs"][0]
    np.testing.assert_allclose(an[labels.index("R_SOL")], traj.act[:, 0, 7], **F32)
    np.testing.assert_allclose(an[labels.index("L_HFL")], traj.act[:, 1, 0], **F32)


def test_opensim_files_read_back_in_degrees_with_the_force_and_cop_per_foot(recorded):
    traj, mo, out = recorded
    head, kin = read_storage(out / "run_kinematics.mot")
    assert head["inDegrees"] == "yes" and list(kin)[:4] == ["time", "pelvis_tilt", "pelvis_tx", "pelvis_ty"]
    np.testing.assert_allclose(kin["time"], traj.t, rtol=1e-6)
    np.testing.assert_allclose(np.diff(kin["time"]), 1.0 / RATE, rtol=1e-6)
    q = traj.qpos
    np.testing.assert_allclose(kin["hip_flexion_r"], -np.degrees(q[:, 3]), rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(kin["knee_angle_l"], -np.degrees(q[:, 7]), rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(kin["ankle_angle_r"], -np.degrees(q[:, 5]), rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(kin["pelvis_tilt"], -np.degrees(q[:, 2]), rtol=1e-5, atol=1e-3)
    assert np.all(kin["knee_angle_r"][np.degrees(q[:, 4]) > 5.0] < 0)  # flexed knees are negative in OpenSim
    # gait10dof18musc's hip joint, from its pelvis pose, is this model's hip (m)
    a = np.radians(kin["pelvis_tilt"])
    hx, hy = -0.0707, -0.0661
    np.testing.assert_allclose(kin["pelvis_tx"] + hx * np.cos(a) - hy * np.sin(a), q[:, 0], atol=1e-6)
    np.testing.assert_allclose(kin["pelvis_ty"] + hx * np.sin(a) + hy * np.cos(a), q[:, 1], atol=1e-6)

    head, act = read_storage(out / "run_activations.sto")
    assert head["inDegrees"] == "no" and len(act) == 1 + 18
    np.testing.assert_allclose(act["/forceset/soleus_r/activation"], traj.act[:, 0, 7], **F32)
    np.testing.assert_allclose(act["/forceset/iliopsoas_l/activation"], traj.act[:, 1, 0], **F32)

    _, grf = read_storage(out / "run_grf.mot")
    xml = ET.parse(out / "run_grf.xml").getroot()
    assert xml.find("ExternalLoads/datafile").text == "run_grf.mot"
    forces = {e.get("name"): e for e in xml.iter("ExternalForce")}
    assert {f.find("applied_to_body").text for f in forces.values()} == {"calcn_r", "calcn_l"}
    for k, side in enumerate(("right", "left")):
        e = forces[side]
        v, p, tq = (e.find(t).text for t in ("force_identifier", "point_identifier", "torque_identifier"))
        for pre in (v, p, tq):  # every identifier names three columns of the .mot
            assert all(f"{pre}{ax}" in grf for ax in "xyz"), pre
        np.testing.assert_allclose(grf[f"{v}x"], traj.grf[:, k, 0], rtol=1e-5, atol=1e-3)  # forward, N
        np.testing.assert_allclose(grf[f"{v}y"], traj.grf[:, k, 1], rtol=1e-5, atol=1e-3)  # up, N
        assert np.all(grf[f"{v}z"] == 0) and all(np.all(grf[f"{tq}{ax}"] == 0) for ax in "xyz")
        on = traj.grf[:, k, 1] > 50.0
        # the point: the moment of the heel and ball forces about it vanishes (OpenSim frame: y up)
        pts = np.stack([mo.markers[:, 1 + 5 * k + 3], mo.markers[:, 1 + 5 * k + 4]], 1)  # heel, ball (n, 2, 3)
        fp = traj.grf_pts[:, k]
        mom = np.sum((pts[..., 0] - grf[f"{p}x"][:, None]) * fp[..., 1]
                     - (pts[..., 2] - grf[f"{p}y"][:, None]) * fp[..., 0], 1)
        np.testing.assert_allclose(mom[on], 0.0, atol=1e-3)  # N m
        np.testing.assert_allclose(grf[f"{p}z"], 0.1 if side == "right" else -0.1)  # OpenSim's Z is to the right

    # the markers file: OpenSim's frame, mm, the same rate
    lines = (out / "run_markers.trc").read_text().splitlines()
    rate, _, n_frames, n_markers, units = lines[2].split("\t")[:5]
    assert float(rate) == RATE and int(n_frames) == len(traj.t) and units == "mm"
    row = np.array(lines[6].split("\t")[2:], float).reshape(int(n_markers), 3)  # the first frame
    np.testing.assert_allclose(row[1], [q[0, 0] * MM, q[0, 1] * MM, 100.0], rtol=1e-5)  # R_HIP: Z right


def test_the_external_loads_xml_in_the_docs_is_the_one_written():
    import re
    from experiments.beyond.export import external_loads_xml
    text = (ROOT / "docs" / "export.md").read_text()
    block = re.search(r"<!-- external-loads.*?-->\s*```xml\n(.*?)```", text, re.S).group(1)
    assert block == external_loads_xml("smoke_v3.00_grf.mot")


def test_cli_export_writes_refuses_to_overwrite_and_checks_its_flags(tmp_path, capsys):
    from experiments import cli
    res = make_result(tmp_path)
    out = tmp_path / "out"
    # the fixture's length: the same recording program, compiled once (the persistent compilation cache)
    argv = ["export", str(res), "--format", "c3d", "--t-sim", str(T_SIM), "--out", str(out)]
    assert cli.main(argv) == 0
    assert (out / "smoke_v3.00.c3d").is_file() and "exported 160 frames at 200 Hz" in capsys.readouterr().err
    before = (out / "smoke_v3.00.c3d").read_bytes()
    assert cli.main(argv) == 2  # refused before it records anything
    assert "smoke_v3.00.c3d exists; pass --overwrite" in capsys.readouterr().err
    assert (out / "smoke_v3.00.c3d").read_bytes() == before
    assert cli.main(argv[:-2] + ["--speed", "12", "--out", str(tmp_path / "o2")]) == 2
    assert "--speed 12.0: must lie in (0, 10) m/s" in capsys.readouterr().err and not (tmp_path / "o2").exists()
    with pytest.raises(SystemExit):
        cli.main(["export", str(res), "--format", "trc"])
    assert cli.main(["export", str(tmp_path / "nothing"), "--format", "c3d"]) == 2
