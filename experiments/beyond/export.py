"""`neuromech export`: a result's recorded motion, ground forces and muscle activations in the field's
formats, C3D (Mokka, Visual3D, OpenSim's C3D reader; written with ezc3d) and OpenSim text files (.mot
kinematics in degrees, .sto activations, .mot ground reaction forces with their ExternalLoads .xml, .trc
markers). How to open them: docs/export.md.

The model is planar (the sagittal plane); the files are 3-D with each leg at its MJCF offset (right
y = -0.1 m, left +0.1 m, `neuromech.skeleton.mjcf`). C3D is written in the model's world frame (X forward,
Y left, Z up) in mm; the OpenSim files in OpenSim's ground frame (X forward, Y up, Z right) in m. The
coordinates and muscles carry the names of OpenSim's gait10dof18musc model, whose 9 muscles per leg are
this model's 9 (MUSCLE_NAMES).

The ground reaction force of a foot is the sum of its heel and ball forces as the step applied them
(`envs.rollout.Trajectory.grf_pts`); its point of application (the centre of pressure) is where the
line of action of that sum crosses the height of the contact points weighted by their normal force.
The heel and ball forces lie in one plane, so the moment left about that point is zero: the free moment
is zero, and the torque columns say so.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from neuromech.body import MUSCLES
from optim import checkpoint

FORMATS = ("c3d", "opensim")
LEGS = ("r", "l")
LEG_Y = (-0.1, 0.1)  # m, the legs' lateral offsets in the MJCF (right, left)
MARKERS = ("TRUNK",) + tuple(f"{s.upper()}_{p}" for s in LEGS for p in ("HIP", "KNEE", "ANKLE", "HEEL", "BALL"))
# gait10dof18musc's names: its coordinates, and its muscle for each of this model's 9
OSIM_COORDS = ("pelvis_tilt", "pelvis_tx", "pelvis_ty", "hip_flexion_r", "knee_angle_r", "ankle_angle_r",
               "hip_flexion_l", "knee_angle_l", "ankle_angle_l", "lumbar_extension")
MUSCLE_NAMES = {"HFL": "iliopsoas", "GLU": "glut_max", "HAM": "hamstrings", "RF": "rect_fem", "VAS": "vasti",
                "BFSH": "bifemsh", "GAS": "gastroc", "SOL": "soleus", "TA": "tib_ant"}
# m, gait10dof18musc's hip joint in its pelvis frame (x forward, y up): the pelvis origin sits above and in
# front of the hip joint that is this model's trunk origin
OSIM_HIP_IN_PELVIS = (-0.0707, -0.0661)
# OpenSim's own gait example names the feet's columns so (ExternalLoads identifiers): right, left
GRF_PREFIX = {"r": "", "l": "1_"}
F_LOADED = 1.0  # N: below it a foot carries no load and its centre of pressure is its heel-ball midpoint
ANGLE_LABELS = tuple(f"{s.upper()}{j}Angles" for s in LEGS for j in ("Hip", "Knee", "Ankle"))


@dataclasses.dataclass(frozen=True)
class Motion:
    """A recorded rollout in export form: SI units in the model's world frame (x forward, y left, z up)."""

    t: np.ndarray  # (n,) s
    rate: float  # Hz, samples per second
    q: np.ndarray  # (n, 9) qpos: rootx, rootz m, trunk pitch rad, then hip, knee, ankle rad (right, left)
    markers: np.ndarray  # (n, len(MARKERS), 3) m
    force: np.ndarray  # (n, 2, 3) N ground reaction force on each foot (right, left)
    cop: np.ndarray  # (n, 2, 3) m its point of application
    act: np.ndarray  # (n, 2, 9) muscle activations (1), MUSCLES order


def centre_of_pressure(p: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per foot, the sum of its point forces and the point where its line of action crosses the
    load-weighted height of the points. p (..., 2 legs, 2 points, [x, z]) m heel and ball positions;
    f (..., 2, 2, [F_t, F_n]) N their forces. Returns (cop (..., 2, [x, z]) m, force (..., 2, [F_t, F_n]) N);
    an unloaded foot (F_n < F_LOADED) gets its heel-ball midpoint."""
    ft, fn = f[..., 0], f[..., 1]
    Fn, Ft = fn.sum(-1), ft.sum(-1)
    loaded = Fn > F_LOADED
    share = np.where(loaded[..., None], fn / np.where(loaded, Fn, 1.0)[..., None], 0.5)
    z = np.sum(share * p[..., 1], axis=-1)
    # moment balance about (x, z): sum_i (x_i - x) fn_i - (z_i - z) ft_i = 0
    x = np.sum(share * p[..., 0], axis=-1) - np.where(
        loaded, np.sum((p[..., 1] - z[..., None]) * ft, axis=-1) / np.where(loaded, Fn, 1.0), 0.0)
    return np.stack([x, z], -1), np.stack([Ft, Fn], -1)


def motion(traj, seg, dt: float) -> Motion:
    """The export form of a recording: traj an `envs.rollout.Trajectory` of one rollout (NumPy, leading
    axis = sample), seg the `neuromech.body.Segments` it ran with, dt s between samples."""
    import jax

    from neuromech import skeleton
    q = np.asarray(traj.qpos, np.float64)
    pts = np.asarray(jax.vmap(lambda qp: skeleton.points(seg, qp))(traj.qpos), np.float64)  # (n, 9, [x, z])
    n = len(q)
    hip = q[:, 0:2]
    per_leg = [(hip, pts[:, 7 + k], pts[:, 5 + k], pts[:, 2 * k], pts[:, 2 * k + 1]) for k in range(2)]
    xz = [pts[:, 4]] + [m for leg in per_leg for m in leg]
    y = [0.0] + [LEG_Y[k] for k in range(2) for _ in range(5)]
    markers = np.stack([np.stack([m[:, 0], np.full(n, yy), m[:, 1]], -1) for m, yy in zip(xz, y)], axis=1)
    cop_xz, f = centre_of_pressure(pts[:, :4].reshape(n, 2, 2, 2), np.asarray(traj.grf_pts, np.float64))
    ys = np.broadcast_to(np.asarray(LEG_Y), (n, 2))
    cop = np.stack([cop_xz[..., 0], ys, cop_xz[..., 1]], -1)
    force = np.stack([f[..., 0], np.zeros((n, 2)), f[..., 1]], -1)
    t = np.round(np.asarray(traj.t, np.float64) / dt) * dt  # the float32 sample times on their grid
    return Motion(t=t, rate=1.0 / dt, q=q, markers=markers, force=force, cop=cop,
                  act=np.asarray(traj.act, np.float64))


# ---------------------------------------------------------------- OpenSim
def osim_coordinates(q: np.ndarray) -> np.ndarray:
    """(n, len(OSIM_COORDS)) gait10dof18musc's coordinates of qpos q (n, 9): degrees and m. Its hinges turn
    about OpenSim's +Z (to the right), ours about MuJoCo's +y (to the left): every angle changes sign."""
    tilt = -q[:, 2]  # rad, pelvis_tilt > 0 leans back
    hx, hy = OSIM_HIP_IN_PELVIS
    px = q[:, 0] - (hx * np.cos(tilt) - hy * np.sin(tilt))  # the pelvis origin, from the hip joint
    py = q[:, 1] - (hx * np.sin(tilt) + hy * np.cos(tilt))
    deg = np.degrees
    return np.stack([deg(tilt), px, py, deg(-q[:, 3]), deg(-q[:, 4]), deg(-q[:, 5]),
                     deg(-q[:, 6]), deg(-q[:, 7]), deg(-q[:, 8]), np.zeros(len(q))], -1)


def to_osim(v: np.ndarray) -> np.ndarray:
    """Vectors (..., 3) from the model's frame (x forward, y left, z up) to OpenSim's (X forward, Y up, Z right)."""
    return np.stack([v[..., 0], v[..., 2], -v[..., 1] + 0.0], -1)  # + 0.0: no "-0" in the files


def _table(path: Path, name: str, t: np.ndarray, columns: dict[str, np.ndarray], in_degrees: bool) -> Path:
    """An OpenSim storage file (.mot / .sto): its header, then tab-separated rows with a time column."""
    head = [name, "version=1", f"nRows={len(t)}", f"nColumns={len(columns) + 1}",
            f"inDegrees={'yes' if in_degrees else 'no'}", "endheader", "\t".join(["time", *columns])]
    data = np.column_stack([t, *columns.values()])
    checkpoint.write_atomic(path, "\n".join(head) + "\n" + "\n".join("\t".join(f"{v + 0.0:.8g}" for v in row) for row in data) + "\n")
    return path


def grf_columns(mo: Motion) -> dict[str, np.ndarray]:
    """The ground reaction force .mot's columns (N, m, N m in OpenSim's frame), one set per foot."""
    cols = {}
    force, cop = to_osim(mo.force), to_osim(mo.cop)
    sets = [(k, "ground_force_v", force) for k in range(2)] + [(k, "ground_force_p", cop) for k in range(2)]
    sets = sorted(sets, key=lambda x: x[0]) + [(k, "ground_torque_", np.zeros_like(force)) for k in range(2)]
    for k, what, v in sets:  # OpenSim's example order: each foot's force and point, then the torques
        for i, ax in enumerate("xyz"):
            cols[f"{GRF_PREFIX[LEGS[k]]}{what}{ax}"] = v[:, k, i]
    return cols


def external_loads_xml(grf_file: str) -> str:
    """The ExternalLoads of the .mot `grf_file`: each foot's force on gait10dof18musc's calcn body."""
    forces = "".join(f"""
      <ExternalForce name="{side}">
        <applied_to_body>calcn_{s}</applied_to_body>
        <force_expressed_in_body>ground</force_expressed_in_body>
        <point_expressed_in_body>ground</point_expressed_in_body>
        <force_identifier>{GRF_PREFIX[s]}ground_force_v</force_identifier>
        <point_identifier>{GRF_PREFIX[s]}ground_force_p</point_identifier>
        <torque_identifier>{GRF_PREFIX[s]}ground_torque_</torque_identifier>
        <data_source_name>{grf_file}</data_source_name>
      </ExternalForce>""" for s, side in zip(LEGS, ("right", "left")))
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
  <ExternalLoads name="neuromech_grf">
    <objects>{forces}
    </objects>
    <groups />
    <datafile>{grf_file}</datafile>
  </ExternalLoads>
</OpenSimDocument>
"""


def write_trc(path: Path, mo: Motion) -> Path:
    """The markers as an OpenSim .trc (mm, OpenSim's frame)."""
    n, m = mo.markers.shape[:2]
    xyz = to_osim(mo.markers) * 1e3
    head = ["PathFileType\t4\t(X/Y/Z)\t" + path.name,
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
            f"{mo.rate:g}\t{mo.rate:g}\t{n}\t{m}\tmm\t{mo.rate:g}\t1\t{n}",
            "Frame#\tTime\t" + "\t\t\t".join(MARKERS) + "\t\t",
            "\t\t" + "\t".join(f"{a}{i + 1}" for i in range(m) for a in "XYZ"), ""]
    rows = [f"{i + 1}\t{mo.t[i]:.8g}\t" + "\t".join(f"{v:.6f}" for v in xyz[i].ravel()) for i in range(n)]
    checkpoint.write_atomic(path, "\n".join(head + rows) + "\n")
    return path


def write_opensim(out: Path, stem: str, mo: Motion) -> list[Path]:
    """The OpenSim files of `mo` in `out`: kinematics .mot, activations .sto, GRF .mot + .xml, markers .trc."""
    coords = osim_coordinates(mo.q)
    acts = {f"/forceset/{MUSCLE_NAMES[m]}_{s}/activation": mo.act[:, k, j]
            for k, s in enumerate(LEGS) for j, m in enumerate(MUSCLES)}
    grf = out / f"{stem}_grf.mot"
    files = [_table(out / f"{stem}_kinematics.mot", f"{stem}_kinematics", mo.t, dict(zip(OSIM_COORDS, coords.T)), True),
             _table(out / f"{stem}_activations.sto", f"{stem}_activations", mo.t, acts, False),
             _table(grf, f"{stem}_grf", mo.t, grf_columns(mo), False)]
    xml = out / f"{stem}_grf.xml"
    checkpoint.write_atomic(xml, external_loads_xml(grf.name))
    return files + [xml, write_trc(out / f"{stem}_markers.trc", mo)]


# ---------------------------------------------------------------- C3D
def plate_channels(mo: Motion) -> tuple[np.ndarray, np.ndarray]:
    """One virtual type-2 force plate per foot, lying at z = 0 along the whole course in the model's frame
    (so its frame is the model's): (channels (n, 2, 6) [Fx, Fy, Fz N, Mx, My, Mz N mm] about each plate's
    centre, corners (2, 4, 3) mm). A reader's centre of pressure (-My/Fz, Mx/Fz) is then where the force's
    line of action crosses the floor, z = 0."""
    x0, x1 = mo.markers[..., 0].min() - 1.0, mo.markers[..., 0].max() + 1.0
    corners, channels = [], []
    for k, y in enumerate(LEG_Y):
        y0, y1 = (y - 0.1, y + 0.1)
        c = np.array([[x1, y1, 0.0], [x0, y1, 0.0], [x0, y0, 0.0], [x1, y0, 0.0]])  # X = c0-c1, Y = c0-c3: Z up
        r = (mo.cop[:, k] - c.mean(0)) * 1e3  # mm, from the plate's centre
        m = np.cross(r, mo.force[:, k])
        corners.append(c * 1e3)
        channels.append(np.concatenate([mo.force[:, k], m], -1))
    return np.stack(channels, 1), np.stack(corners)


def write_c3d(path: Path, mo: Motion) -> Path:
    """`mo` as a C3D: markers (mm) and sagittal joint angles (deg, POINT:ANGLES; Plug-in Gait's signs:
    flexion and dorsiflexion positive) as points; two force plates (FORCE_PLATFORM type 2, channels per
    `plate_channels`) and the 18 activations as analog channels, all at the sample rate."""
    try:
        import ezc3d
    except ImportError:  # an environment gap: one line, not a traceback (experiments.cli)
        raise ImportError("--format c3d needs ezc3d: pip install -e '.[export]' (pinned in "
                                  "pyproject.toml)") from None

    n = len(mo.t)
    angles = np.degrees(np.stack([-mo.q[:, 3], mo.q[:, 4], -mo.q[:, 5], -mo.q[:, 6], mo.q[:, 7], -mo.q[:, 8]], 1))
    pts = np.concatenate([mo.markers * 1e3, np.stack([angles, np.zeros((n, 6)), np.zeros((n, 6))], -1)], 1)
    ch, corners = plate_channels(mo)
    fp_labels = [f"{c}{k + 1}" for k in range(2) for c in ("Fx", "Fy", "Fz", "Mx", "My", "Mz")]
    act_labels = [f"{s.upper()}_{m}" for s in LEGS for m in MUSCLES]
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([mo.rate])
    c["parameters"]["POINT"]["LABELS"]["value"] = list(MARKERS + ANGLE_LABELS)
    c.add_parameter("POINT", "UNITS", "mm")
    c.add_parameter("POINT", "ANGLES", list(ANGLE_LABELS))
    c.add_parameter("POINT", "ANGLE_UNITS", "deg")
    c["parameters"]["ANALOG"]["RATE"]["value"] = np.array([mo.rate])
    c["parameters"]["ANALOG"]["LABELS"]["value"] = fp_labels + act_labels
    c.add_parameter("ANALOG", "UNITS", ["N", "N", "N", "Nmm", "Nmm", "Nmm"] * 2 + ["1"] * len(act_labels))
    for name, values, dims in (("USED", [2], [1]), ("TYPE", [2, 2], [2]), ("ZERO", [1, 0], [2]),
                               ("CHANNEL", list(range(1, 13)), [6, 2])):  # CHANNEL: 6 per plate, 1-based
        p = ezc3d.ezc3d.Parameter(name, "")  # integers (add_parameter stores lists as floats)
        p.set(ezc3d.ezc3d.VecInt(values), dims)
        c["parameters"].add_parameter("FORCE_PLATFORM", p)
    c.add_parameter("FORCE_PLATFORM", "CORNERS", np.transpose(corners, (2, 1, 0)))  # (3, 4, 2)
    c.add_parameter("FORCE_PLATFORM", "ORIGIN", np.zeros((3, 2)))
    c["data"]["points"] = np.concatenate([np.transpose(pts, (2, 1, 0)), np.ones((1, pts.shape[1], n))], 0)
    analogs = np.concatenate([ch.reshape(n, 12), mo.act.reshape(n, 18)], 1)
    c["data"]["analogs"] = np.transpose(analogs)[None]
    c.write(str(path))
    return path


# ---------------------------------------------------------------- the command
@dataclasses.dataclass(frozen=True)
class Request:
    """What to record of a result: its stored best of `search` at `speed` m/s for `t_sim` s on its own course."""

    res: object  # experiments.api.Result
    search: int
    speed: float  # m/s
    t_sim: float  # s

    @property
    def stem(self) -> str:
        """The exported files' name: the config and the speed."""
        return f"{self.res.cfg.name}_v{self.speed:.2f}"


def request(result: str | Path, speed: float | None = None, t_sim: float | None = None) -> Request:
    """Check the arguments of an export of `result`: speed m/s (default the result's own; a w sweep takes
    its search nearest to it, a K or dc policy runs at it, default v_ref), t_sim s (default the config's).
    ValueError naming the flag and its range."""
    from experiments.api import load_result

    if speed is not None and not 0.0 < speed < 10.0:
        raise ValueError(f"--speed {speed}: must lie in (0, 10) m/s")
    if t_sim is not None and not 0.0 < t_sim <= 600.0:
        raise ValueError(f"--t-sim {t_sim}: must lie in (0, 600] s")
    res = load_result(result)
    cfg, search = res.cfg, 0
    if cfg.search == "w":
        v = cfg.speeds
        search = 0 if speed is None else min(range(len(v)), key=lambda i: abs(v[i] - speed))
        speed = v[search]
    elif speed is None:
        speed = cfg.v_ref
    return Request(res=res, search=search, speed=float(speed), t_sim=float(t_sim or cfg.t_sim))


def record(req: Request, stride: int = 10):
    """The rollout of `req`, every `stride`-th step: an `envs.rollout.Trajectory` (NumPy)."""
    cfg = req.res.cfg
    seed = cfg.terrain.seeds[0] if cfg.terrain.kind == "rough" else None
    spec = req.res.scenario(v_tgt=req.speed, t_end=req.t_sim, rough_seed=seed)
    return req.res.record(spec, stride=stride, search=req.search)


def file_names(fmt: str, stem: str) -> list[str]:
    """The files an export in format `fmt` writes."""
    if fmt == "c3d":
        return [f"{stem}.c3d"]
    return [f"{stem}{s}" for s in ("_kinematics.mot", "_activations.sto", "_grf.mot", "_grf.xml", "_markers.trc")]


def export(result: str | Path, fmt: str, out: str | Path | None = None, speed: float | None = None,
           t_sim: float | None = None, overwrite: bool = False, stride: int = 10, log=print) -> list[Path]:
    """`neuromech export`: record the result and write its files in format `fmt` (FORMATS) to `out`
    (default RESULT/export). Files that are there are refused, before anything runs, unless `overwrite`."""
    from neuromech.body import DEFAULT

    if fmt not in FORMATS:
        raise ValueError(f"--format {fmt}: one of {', '.join(FORMATS)}")
    req = request(result, speed, t_sim)
    out = Path(out) if out else req.res.folder / "export"
    names = file_names(fmt, req.stem)
    there = [n for n in names if (out / n).exists()]
    if there and not overwrite:
        raise ValueError(f"{out / there[0]} exists; pass --overwrite to replace it, or choose another --out")
    log(f"recording {req.res.cfg.name} (search {req.search}) at {req.speed:.2f} m/s for {req.t_sim:g} s ...")
    # every config runs the default body (`experiments.configs.config.Config.env_kwargs` sets none)
    mo = motion(record(req, stride), DEFAULT.seg, stride * req.res.cfg.dt)
    out.mkdir(parents=True, exist_ok=True)
    files = [write_c3d(out / names[0], mo)] if fmt == "c3d" else write_opensim(out, req.stem, mo)
    log(f"exported {len(mo.t)} frames at {mo.rate:g} Hz ({mo.t[-1]:.2f} s): " + ", ".join(str(f) for f in files))
    return files
