"""The 64-entry control-parameter vector `w` of the reflex controller: names, units, defaults, bounds.

Order and names follow facts §5.4 (NT-ctrl `assignGainsSagittal.m`, the "n = 64" of the paper); the
defaults are the hand-tuned "Song" values of NT-ctrl `ControlParams.m`.

Conventions inside `w` (what `neuromech.reflex.control` expects):
  * Gains on muscle forces are stored NORMALISED by F_max: they are stimulation per unit of F/F_max,
    so #1 `G_GLU_st` = 1.0 means S_GLU += 1.0 * F_GLU / F_max,GLU (facts lists 1.0/F_max,GLU in 1/N).
    The controller does the division by F_max (`CtrlConsts.f_max`).
  * Gains on fiber lengths act on l_ce / l_opt (unit "1/l_opt" means stimulation per l_opt), gains on
    fiber velocities on v_ce in l_opt/s (unit "s/l_opt").
  * Angles are radians (defaults and bounds are written in degrees here and converted once);
    degrees appear only in the generated docs table.

Search bounds are a CHOICE (facts §5.4: Song's bounds were not found). The rules used:
  * positive gains and the feedback constants C_d, C_v: log-scaled over [default/10, default*10];
  * the contralateral M4 gains (default 0.1): log over [0.01, 1];
  * prestimulations: linear [0.01, 0.5] (0.01 is the stimulation floor of the controller);
  * length offsets: linear, around the working range of l_ce/l_opt (0.5..1.5) widened to hold the default;
  * angles: alpha_0 [50, 90] deg, d_alpha [0, 30] deg, theta_ref [-10, 30] deg;
  * T_st, T_sw: linear [0, 3] (above ~3 the clipped transition factors saturate at contralateral load 1);
  * S_thr: linear [0.1, 1]; l_clr: linear [0.60, 0.91] m (the leg must be able to fold to it and
    l_clr < l_thigh + l_shank = 0.92 m keeps phi_clr below 180 deg).
`python -m neuromech.wparams` regenerates `docs/w_table.md`.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

_DEG = math.pi / 180.0

# Relative slack on the range check of `load`/`save`: a float32 w clipped exactly to a bound may
# read back one float32 ulp (~6e-8 relative) outside the float64 bound.
RANGE_RTOL = 1e-6


class WEntry(NamedTuple):
    """One entry of `w`. `default`, `lo`, `hi` are in `unit` (SI; radians for angles)."""

    name: str  # python identifier, also the JSON key
    module: str  # M1..M10, supraspinal, phase, trans, prestim
    unit: str
    default: float
    lo: float
    hi: float
    log: bool  # search this entry in log space (then lo > 0)
    desc: str = ""  # the facts-sheet symbol / meaning


def _gain(name, module, unit, default, desc, span=10.0) -> WEntry:
    """A positive gain, log-scaled over [default/span, default*span] (CHOICE, see module doc)."""
    return WEntry(name, module, unit, float(default), default / span, default * span, True, desc)


def _lin(name, module, unit, default, lo, hi, desc) -> WEntry:
    return WEntry(name, module, unit, float(default), float(lo), float(hi), False, desc)


def _deg(name, module, default_deg, lo_deg, hi_deg, desc) -> WEntry:
    """An angle given in degrees, stored in radians."""
    return WEntry(name, module, "rad", default_deg * _DEG, lo_deg * _DEG, hi_deg * _DEG, False, desc)


def _pre(phase: str, mus: str, default: float) -> WEntry:
    return _lin(f"pre_{phase}_{mus}", "prestim", "1", default, 0.01, 0.5,
                f"prestimulation of {mus} in {'stance' if phase == 'st' else 'swing'}")


_K_RF = 0.2400  # facts §5.1 k_RF (1/rad); the defaults #24, #30 are written in terms of it
_K_HAM = 0.3271  # facts §5.1 k_HAM (1/rad); #26, #31
_MUS = ("HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")
_PRE_ST = (0.05, 0.05, 0.05, 0.01, 0.08, 0.02, 0.01, 0.01, 0.01)  # facts §5.4 #46-54
_PRE_SW = (0.01, 0.01, 0.01, 0.01, 0.01, 0.02, 0.01, 0.01, 0.01)  # facts §5.4 #55-63

TABLE: tuple[WEntry, ...] = (
    # M1 compliant leg (positive force feedback), facts §5.4 #1-3
    _gain("G_GLU_st", "M1", "1/F_max", 1.0, "G_F,GLU,st: S_GLU += G F_GLU/F_max"),
    _gain("G_VAS_st", "M1", "1/F_max", 1.2, "G_F,VAS,st"),
    _gain("G_SOL_st", "M1", "1/F_max", 1.2, "G_F,SOL,st"),
    # M2 no knee hyperextension, #4-9
    _gain("G_HAM_st", "M2", "1/F_max", 1.0, "G_F,HAM,st"),
    _lin("loff_BFSH_VAS", "M2", "l_opt", 2.0, 0.5, 2.5, "l_off BFSH->VAS (inactive at default)"),
    _gain("G_BFSH_VAS", "M2", "1/l_opt", 0.068, "G_L BFSH->VAS: S_VAS -= G [l_BFSH - l_off]+"),
    _lin("loff_BFSH", "M2", "l_opt", 1.1, 0.5, 2.0, "l_off BFSH"),
    _gain("G_BFSH", "M2", "1/l_opt", 2.0, "G_L BFSH"),
    _gain("G_GAS_st", "M2", "1/F_max", 1.22, "G_F,GAS,st"),
    # M3 trunk balance, #10-14
    _gain("kp_HFL", "M3", "1/rad", 1.0, "kp theta->HFL"),
    _gain("kd_HFL", "M3", "s/rad", 0.3, "kd theta->HFL"),
    _gain("kp_GLU", "M3", "1/rad", 0.5, "kp theta->GLU"),
    _gain("kd_GLU", "M3", "s/rad", 0.1, "kd theta->GLU"),
    _gain("k_GLU_HAM", "M3", "1", 1.0, "k GLU->HAM (M3 and M4)"),
    # M4 compensate contralateral swing, #15-18
    _gain("g_GLUc_HFL", "M4", "1", 0.1, "g S_GLU,c -> HFL"),
    _gain("g_HAMc_HFL", "M4", "1", 0.1, "g S_HAM,c -> HFL"),
    _gain("g_HFLc_GLU", "M4", "1", 0.1, "g S_HFL,c -> GLU"),
    _gain("g_RFc_GLU", "M4", "1", 0.1, "g S_RF,c -> GLU"),
    # M5 ankle flexion, #19-23
    _lin("loff_TA_st", "M5", "l_opt", 1 - 0.65 * 0.56, 0.3, 1.2, "l_off TA stance (1 - 0.65 w)"),
    _gain("G_TA_st", "M5", "1/l_opt", 1.1, "G_L TA stance"),
    _gain("G_SOL_TA", "M5", "1/F_max", 0.4, "G_F SOL->TA (negative feedback)"),
    _gain("G_TA_sw", "M5", "1/l_opt", 1.1, "G_L TA swing"),
    _lin("loff_TA_sw", "M5", "l_opt", 1 - 0.65 * 0.56, 0.3, 1.2, "l_off TA swing"),
    # M6 swing hip (leg placement), #24-27
    _gain("G_RF_HFL", "M6", "1/l_opt", 1 / _K_RF, "G_L RF->HFL = 1/k_RF"),
    _gain("Gv_RF_HFL", "M6", "s/l_opt", 0.5, "G_V RF->HFL"),
    _gain("G_HAM_GLU", "M6", "1/l_opt", 0.5 / _K_HAM, "G_L HAM->GLU = 0.5/k_HAM"),
    _gain("Gv_HAM_GLU", "M6", "s/l_opt", 0.5, "G_V HAM->GLU"),
    # M7 knee flexion, #28
    _gain("Gv_RF_BFSH", "M7", "s/l_opt", 0.4 * 0.08 / (0.08 * 0.3),
          "G_V RF->BFSH = 0.4 l_opt,RF/(r_RFh rho_RFh)"),
    # M8 knee damp/hold, #29-30
    _gain("Gv_VAS_RF", "M8", "s/l_opt", 0.08 * 0.12 / (0.04 * 0.7),
          "G_V VAS->RF = 0.08 l_opt,BFSH/(r_BFSH rho_BFSH)"),
    _gain("Gv_BFSH", "M8", "s^2/(l_opt rad^2)", 2.5 / _K_RF,
          "G_V BFSH = 2.5/k_RF (product law, docs/controller.md)"),
    # M9 leg stop, #31-34
    _gain("G_HAM_sw", "M9", "1/l_opt", 2 / _K_HAM, "G_L HAM swing = 2/k_HAM"),
    _gain("G_HAM_BFSH", "M9", "1", 6.0, "G S_HAM->BFSH"),
    _gain("G_HAM_GAS", "M9", "1", 2.0, "G S_HAM->GAS"),
    _lin("S_thr", "M9", "1", 0.65, 0.1, 1.0, "S_HAM threshold"),
    # M10 stance preparation, #35-38
    _gain("G_HFL_sw", "M10", "1/l_opt", 0.4, "G_L HFL swing"),
    _gain("G_GLU_sw", "M10", "1/l_opt", 0.4, "G_L GLU swing"),
    _lin("loff_VAS_sw", "M10", "l_opt", 0.1, 0.0, 1.5, "l_off VAS swing (as written in NT-ctrl)"),
    _gain("G_VAS_sw", "M10", "1/l_opt", 0.3, "G_L VAS swing"),
    # phase logic and supraspinal layer, #39-45
    _lin("l_clr", "phase", "m", 0.85, 0.60, 0.91, "leg clearance length (ends Sw1)"),
    _deg("alpha_0", "supraspinal", 70.0, 50.0, 90.0, "alpha_0 of alpha_tgt = alpha_0 - C_d d - C_v v"),
    _gain("C_d", "supraspinal", "rad/m", 5.0 * _DEG, "C_d (5 deg/m)"),
    _gain("C_v", "supraspinal", "rad s/m", 5.0 * _DEG, "C_v (5 deg s/m)"),
    _deg("d_alpha", "phase", 12.0, 0.0, 30.0, "Delta alpha (Sw3 trigger, M6 GLU, M9 target)"),
    _lin("T_st", "trans", "1", 1.0, 0.0, 3.0, "T_st: stance reflexes x (1 - T_st L_c) in sw0"),
    _lin("T_sw", "trans", "1", 1.0, 0.0, 3.0, "T_sw: M6, M7 x T_sw L_c in sw0"),
    # prestimulations, #46-63
    *(_pre("st", m, p) for m, p in zip(_MUS, _PRE_ST)),
    *(_pre("sw", m, p) for m, p in zip(_MUS, _PRE_SW)),
    # #64
    _deg("theta_ref", "M3", 1.0, -10.0, 30.0, "theta_ref: trunk lean reference (forward +)"),
)

NAMES: tuple[str, ...] = tuple(e.name for e in TABLE)
N_W = 64
INDEX: dict[str, int] = {n: i for i, n in enumerate(NAMES)}


def _check_table() -> None:
    if len(TABLE) != N_W:
        raise ValueError(f"wparams.TABLE has {len(TABLE)} entries, expected {N_W}")
    if len(set(NAMES)) != N_W:
        raise ValueError("wparams.TABLE names are not unique")
    for e in TABLE:
        if not (e.lo < e.hi and e.lo <= e.default <= e.hi):
            raise ValueError(f"wparams.{e.name}: default {e.default} outside [{e.lo}, {e.hi}] {e.unit}")
        if e.log and e.lo <= 0:
            raise ValueError(f"wparams.{e.name}: log-scaled entry needs lo > 0, got {e.lo}")


_check_table()


def defaults() -> np.ndarray:
    """(64,) float64, the default w (SI, radians)."""
    return np.array([e.default for e in TABLE], dtype=np.float64)


def lower() -> np.ndarray:
    """(64,) float64 lower search bounds."""
    return np.array([e.lo for e in TABLE], dtype=np.float64)


def upper() -> np.ndarray:
    """(64,) float64 upper search bounds."""
    return np.array([e.hi for e in TABLE], dtype=np.float64)


def is_log() -> np.ndarray:
    """(64,) bool, True where the entry is searched in log space."""
    return np.array([e.log for e in TABLE], dtype=bool)


# W: one named scalar field per entry, generated from TABLE so that the names are defined once.
W = struct.dataclass(type("W", (), {
    "__annotations__": {n: jax.Array for n in NAMES},
    "__module__": __name__,
    "__doc__": "w unpacked by name (fields as in `wparams.TABLE`, each a () array).",
}))


def unpack(w: jax.Array) -> W:
    """(64,) array -> W with one () field per entry (static indexing, jit/vmap safe)."""
    if w.shape != (N_W,):
        raise ValueError(f"w must have shape ({N_W},), got {w.shape}")
    return W(**{n: w[i] for i, n in enumerate(NAMES)})


def pack(p: W) -> jax.Array:
    """W -> (64,) array (inverse of `unpack`)."""
    return jnp.stack([getattr(p, n) for n in NAMES])


def _check_values(where: str, values: dict[str, Any]) -> np.ndarray:
    """Name, finiteness and range checks shared by `save` and `load`; returns (64,) float64."""
    unknown = sorted(set(values) - set(NAMES))
    if unknown:
        raise ValueError(f"{where}: unknown parameter name(s) {unknown}; "
                         f"the allowed names are neuromech.wparams.NAMES")
    missing = [n for n in NAMES if n not in values]
    if missing:
        raise ValueError(f"{where}: missing parameter name(s) {missing}")
    out = np.empty(N_W, dtype=np.float64)
    for i, e in enumerate(TABLE):
        v = values[e.name]
        rng = f"allowed range [{e.lo:.6g}, {e.hi:.6g}] {e.unit}"
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                or not math.isfinite(float(v)):
            raise ValueError(f"{where}: w.{e.name} = {v!r} is not a finite number; {rng}")
        v = float(v)
        tol = RANGE_RTOL * (e.hi - e.lo)
        if not (e.lo - tol <= v <= e.hi + tol):
            raise ValueError(f"{where}: w.{e.name} = {v!r} is outside the {rng}")
        out[i] = v
    return out


def text(w, meta: dict | None = None, where: str = "w") -> str:
    """The named JSON of w, `{"w": {name: value}, "units": {name: unit}, "meta": meta}`, as `save` writes it.

    Raises ValueError (naming `where`) if w is not (64,), not finite or outside the bounds, so that every
    text made can be read back by `load`.
    """
    arr = np.asarray(w, dtype=np.float64)
    if arr.shape != (N_W,):
        raise ValueError(f"{where}: w must have shape ({N_W},), got {arr.shape}")
    _check_values(where, {n: float(arr[i]) for i, n in enumerate(NAMES)})
    doc = {
        "w": {n: float(arr[i]) for i, n in enumerate(NAMES)},
        "units": {e.name: e.unit for e in TABLE},
        "meta": dict(meta or {}),
    }
    try:
        return json.dumps(doc, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: meta is not JSON-serialisable: {err}") from None


def save(path: str | os.PathLike, w, meta: dict | None = None) -> None:
    """Write w as named JSON (`text`), atomically (ValueError naming the file as `text` raises it)."""
    path = Path(path)
    data = text(w, meta, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)  # atomic on POSIX: readers see the old or the new file, never half
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load(path: str | os.PathLike) -> np.ndarray:
    """Read a file written by `save`; returns (64,) float64 in `NAMES` order.

    Raises ValueError naming the file for: invalid JSON, unknown top-level keys, unknown or missing
    names, non-finite values, values outside [lo, hi], and units that differ from the table.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON: {err}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("w"), dict):
        raise ValueError(f'{path}: expected a JSON object with a "w" object of name: value')
    extra = sorted(set(doc) - {"w", "units", "meta"})
    if extra:
        raise ValueError(f'{path}: unknown top-level key(s) {extra}; allowed: "w", "units", "meta"')
    units = doc.get("units", {})
    if not isinstance(units, dict):
        raise ValueError(f'{path}: "units" must be an object of name: unit')
    for e in TABLE:
        if e.name in units and units[e.name] != e.unit:
            raise ValueError(f"{path}: units.{e.name} = {units[e.name]!r}, expected {e.unit!r}")
    return _check_values(str(path), doc["w"])


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def markdown_table() -> str:
    """The docs table of `w` (written to docs/w_table.md by `python -m neuromech.wparams`)."""
    lines = [
        "# The parameter vector w (generated)",
        "",
        "Generated by `python -m neuromech.wparams` from `neuromech/wparams.py`; do not edit by hand.",
        "Order and defaults: facts §5.4. Values are SI (angles in rad, degrees in brackets). Gains on",
        "forces are per F/F_max. Bounds are a CHOICE (Song's bounds are unknown); `log` = searched in",
        "log space.",
        "",
        "| # | name | module | unit | default | lo | hi | scale | meaning |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i, e in enumerate(TABLE):
        vals = [_fmt(e.default), _fmt(e.lo), _fmt(e.hi)]
        if e.unit.startswith("rad"):  # angles and C_d, C_v: the degree reading helps review
            vals = [f"{_fmt(x)} ({x / _DEG:.4g}°)" for x in (e.default, e.lo, e.hi)]
        lines.append(f"| {i + 1} | `{e.name}` | {e.module} | {e.unit} | {vals[0]} | {vals[1]} | "
                     f"{vals[2]} | {'log' if e.log else 'lin'} | {e.desc} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    out = Path(__file__).resolve().parents[1] / "docs" / "w_table.md"
    out.write_text(markdown_table())
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
