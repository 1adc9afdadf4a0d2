"""What a result ran on and what it cost (`provenance.json`), and the strict reading of a stored config.

An optimum is an optimum of one plant: the same w replayed with another muscle update, contact law or
dot precision is another, usually falling, gait. So every result folder records the plant it was found
on and a stored config must name every key of today's `Config`: a key it lacks is refused
(`require_complete`), never filled with today's default.

provenance.json (`PROVENANCE_FILE`):
  plant: code (git commit, dirty = the model/env/optim/experiments code differs from it), dt (s),
         substeps, muscle_substeps, backend (skeleton dynamics), step (the step's implementation: "jax"
         or "fused"), contact (the ground/stop law), dot_precision, device (platform, kind = GPU name or
         CPU model, isa, count), jax (version)
  cost:  generations (done), generations_planned, population, searches, wall_s (the search's own wall
         time, all its processes), machine; runs: one entry per process that worked on it
  reconstructed: the plant and cost keys filled in after the fact (results made before this file
         existed), with `notes` saying from what

Paths in committed files are relative to the repository root (`to_stored`, `from_stored`).
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]
PROVENANCE_FILE = "provenance.json"
FORMAT = 1
# the ground and joint-stop law of the step (docs/model.md, Integration): one-sided, implicit, an
# active-set iteration; results found before 2026-12-17's correction ran a linearised law without the clamp
CONTACT_MODEL = "one-sided implicit (active set, 4 rounds, projected)"
CONTACT_LINEARISED = "linearised implicit (no one-sided clamp; before 2026-12-17)"
# every dot of the step asks for HIGHEST since 2026-12-17 (docs/model.md, Dot precision)
DOT_PRECISION = "float32 (HIGHEST)"
DOT_TF32 = "TF32 (JAX default on an NVIDIA GPU; before 2026-12-17)"
CODE_PATHS = ("neuromech", "envs", "optim", "experiments", "pyproject.toml")  # what `dirty` looks at
# keys of the plant that come from the config (the rest from the code and the machine)
CONFIG_PLANT_KEYS = ("dt", "substeps", "muscle_substeps", "backend")


# ---------------------------------------------------------------- paths in stored files
def to_stored(p: str | Path | None) -> str | None:
    """A path as committed files hold it: relative to the repository root when inside it (POSIX)."""
    if p is None:
        return None
    q = Path(p)
    if q.is_absolute():
        try:
            return q.resolve().relative_to(REPO_ROOT).as_posix()
        except ValueError:
            return str(q)  # outside the checkout (a scratch run): stays absolute, never committed
    return q.as_posix()


def from_stored(p: str | Path | None) -> str | None:
    """A stored path as an absolute one (relative ones are taken from the repository root)."""
    return None if p is None else str((REPO_ROOT / p).resolve())


# ---------------------------------------------------------------- strict stored configs
def missing_keys(stored: Any, full: Any, prefix: str = "") -> list[str]:
    """Key paths of `full` (today's complete dump of the config) that `stored` lacks, recursively
    through tables and lists of tables."""
    out: list[str] = []
    if isinstance(full, dict) and isinstance(stored, dict):
        for k, v in full.items():
            key = f"{prefix}.{k}" if prefix else k
            if k not in stored:
                out.append(key)
            else:
                out += missing_keys(stored[k], v, key)
    elif isinstance(full, list) and isinstance(stored, list):
        for i, (s, f) in enumerate(zip(stored, full)):
            out += missing_keys(s, f, f"{prefix}.{i}")
    return out


def require_complete(stored: dict, cfg, path: str | Path) -> None:
    """ValueError (one line naming the file and the key) when the stored config `stored` lacks a key of
    today's Config `cfg` (validated from it): the value it ran with is unknown, and today's default may
    be another plant (results made with muscle_substeps 1 replay with 8)."""
    miss = missing_keys(stored, json.loads(cfg.model_dump_json()))
    if miss:
        more = f" (and {len(miss) - 1} more: {', '.join(miss[1:4])}{', ...' if len(miss) > 4 else ''})" \
            if len(miss) > 1 else ""
        raise ValueError(f"{to_stored(path)}: the stored config lacks the key {miss[0]}{more}; it is not filled "
                         f"with today's default (another plant): add the value this result ran with")


# ---------------------------------------------------------------- the plant and the machine
def code_version() -> dict:
    """{"commit": git HEAD, "dirty": whether CODE_PATHS differ from it}. A copy of the tree without .git
    (e.g. a working tree carried to a GPU machine) reads NEUROMECH_COMMIT ("<sha>" or "<sha>+dirty") if
    set; else both are None (unknown)."""
    def git(*a):
        return subprocess.run(["git", "-C", str(REPO_ROOT), *a], capture_output=True, text=True, timeout=20)
    try:
        head = git("rev-parse", "HEAD")
        if head.returncode == 0:
            st = git("status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS)
            return {"commit": head.stdout.strip(), "dirty": bool(st.stdout.strip()) if st.returncode == 0 else None}
    except (OSError, subprocess.SubprocessError):
        pass
    env = os.environ.get("NEUROMECH_COMMIT", "").strip()
    if env:
        sha, _, flag = env.partition("+")
        return {"commit": sha, "dirty": flag == "dirty", "from": "NEUROMECH_COMMIT"}
    return {"commit": None, "dirty": None}


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else platform.processor() or the machine type."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_isa() -> str:
    """The vector ISA XLA:CPU is held to (`--xla_cpu_max_isa` in XLA_FLAGS), or "native"."""
    for flag in os.environ.get("XLA_FLAGS", "").split():
        if flag.startswith("--xla_cpu_max_isa="):
            return flag.split("=", 1)[1]
    return "native"


def device_info(devices: int | None = None) -> dict:
    """The device the step runs on: platform, kind (GPU name or CPU model), isa (CPU), count."""
    import jax
    devs = jax.devices()
    n = len(devs) if devices is None else min(int(devices), len(devs))
    d = devs[0]
    if d.platform == "cpu":
        return {"platform": "cpu", "kind": cpu_model(), "isa": cpu_isa(), "count": n}
    return {"platform": d.platform, "kind": str(getattr(d, "device_kind", d.platform)), "isa": None, "count": n}


def machine() -> str:
    """The machine in words (cores and CPU model, and the accelerator when there is one); no host name."""
    return f"{os.cpu_count()}-core {platform.machine()} {cpu_model()}"


def step_impl(cfg) -> str:
    """The implementation of the closed-loop step: "fused" (the kernel backend) or "jax" (the definition)."""
    env = getattr(cfg, "env", None)
    fused = getattr(cfg, "backend", None) == "fused" or getattr(env, "backend", None) == "fused" \
        or getattr(cfg, "step", None) == "fused"
    return "fused" if fused else "jax"


def fused_device_info() -> dict:
    """The device the fused kernel runs on (`envs.fused.target`): numba compiles for the host CPU's own
    vector ISA ("native"), or numba-cuda for the GPU it sees."""
    from envs import fused
    if fused.target() == "gpu":
        from numba import cuda
        name = cuda.get_current_device().name
        return {"platform": "gpu", "kind": name.decode() if isinstance(name, bytes) else str(name), "isa": None,
                "count": 1}
    return {"platform": "cpu", "kind": cpu_model(), "isa": "native", "count": 1}


def plant(cfg, devices: int | None = None) -> dict:
    """The plant `cfg` runs on here and now (the `plant` part of provenance.json); the device is the one the
    step runs on: JAX's, or the fused kernel's."""
    import jax
    step = step_impl(cfg)
    device = fused_device_info() if step == "fused" else device_info(devices)
    return {"code": code_version(), **{k: getattr(cfg, k) for k in CONFIG_PLANT_KEYS}, "step": step,
            "contact": CONTACT_MODEL, "dot_precision": DOT_PRECISION, "device": device,
            "jax": jax.__version__}


# ---------------------------------------------------------------- the file
def read(folder: str | Path) -> dict | None:
    """provenance.json of a result folder, or None when it has none. ValueError when it is damaged."""
    p = Path(folder) / PROVENANCE_FILE
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{p} is not valid JSON (damaged or truncated? {e})") from None


def record(folder: str | Path, cfg, *, generations: int, wall_s: float, process_s: float, first_generation: int,
           devices: int | None = None) -> dict:
    """provenance.json's content after `generations` finished generations: the plant of this process, the
    search's cost so far (wall_s: the search's own, across processes), and the runs before this one kept
    from the file (each process that worked on the result: generations, wall time, machine, commit)."""
    old = read(folder) or {}
    here = plant(cfg, devices)
    run = {"generations": [first_generation, generations], "wall_s": round(process_s, 3), "machine": machine(),
           "device": here["device"]["kind"], "commit": here["code"]["commit"], "dirty": here["code"]["dirty"],
           "ended": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    runs = [r for r in old.get("cost", {}).get("runs", []) if r.get("generations", [0, 0])[0] < first_generation]
    return {"format": FORMAT, "config": cfg.name, "plant": here,
            "cost": {"generations": generations, "generations_planned": cfg.generations,
                     "population": cfg.population, "searches": cfg.n_search, "wall_s": round(wall_s, 3),
                     "machine": machine(), "runs": runs + [run]},
            "reconstructed": [], "notes": ""}


def text(prov: dict) -> str:
    return json.dumps(prov, indent=2) + "\n"


# ---------------------------------------------------------------- saying which plant a command runs on
SHORT = {CONTACT_MODEL: "one-sided contact", CONTACT_LINEARISED: "linearised contact",
         DOT_PRECISION: "float32 dots", DOT_TF32: "TF32 dots"}


def describe(p: dict) -> str:
    """A plant in one line: dt, substeps, muscle substeps, backend, step, contact, dots, device."""
    d = p.get("device") or {}
    dev = d.get("kind") or "?"
    if d.get("platform") == "cpu" and d.get("isa") not in (None, "native"):
        dev += f" ({d['isa']})"
    contact, dots = p.get("contact", "?"), p.get("dot_precision", "?")
    return (f"dt {1e3 * p['dt']:g} ms, substeps {p['substeps']}, muscle_substeps {p['muscle_substeps']}, "
            f"{'planar' if p['backend'] == 'fused' else p['backend']} skeleton, {p.get('step', 'jax')} step, "
            f"{SHORT.get(contact, contact)}, "
            f"{SHORT.get(dots, dots)}, on {dev}")


def _device_note(own: dict, here: dict) -> str:
    """A remark when the result was found on another kind of device (rounding differs, the plant does not)."""
    a, b = own.get("device") or {}, here.get("device") or {}
    if not a or "not recorded" in str(a.get("kind")):
        return "" if a.get("platform") in (None, b.get("platform")) else f" (found on {a.get('platform')})"
    if (a.get("platform"), a.get("kind"), a.get("isa")) == (b.get("platform"), b.get("kind"), b.get("isa")):
        return ""
    return f" (found on {a.get('kind')}{' ' + a['isa'] if a.get('isa') not in (None, 'native') else ''}: " \
           "another device rounds differently)"


def stored_statement(folder: str | Path) -> str:
    """One line for commands that print stored outcomes (`accel`): nothing is simulated; the plant they come from."""
    prov = read(folder)
    if prov is None:
        return f"{to_stored(folder)}: stored outcome (nothing simulated); no {PROVENANCE_FILE}: plant unknown beyond its config"
    rec = " (reconstructed)" if prov.get("reconstructed") else ""
    return f"{to_stored(folder)}: stored outcome (nothing simulated), found on{rec}: {describe(prov.get('plant', {}))}"


def differences(own: dict, here: dict) -> list[str]:
    """The plant keys in which `here` differs from the result's `own` (the device is only rounding and is
    not counted; `statement` names it)."""
    keys = (*CONFIG_PLANT_KEYS, "step", "contact", "dot_precision")
    return [f"{k} {own.get(k)!r} there, {here.get(k)!r} here" for k in keys if own.get(k) != here.get(k)]


def statement(folder: str | Path, cfg, verb: str = "runs") -> str:
    """One line for `plot`, `replay`, `accel`: the plant this command runs on, and whether it is the result's
    own (its provenance.json; the stored config's plant keys otherwise)."""
    here = plant(cfg)
    prov = read(folder)
    head = f"{verb} on: {describe(here)}"
    if prov is None:
        return f"{head}; the result has no {PROVENANCE_FILE}: its config's dt, substeps, muscle_substeps and backend " \
               f"are used, its contact law, dot precision and code version are unknown"
    own = prov.get("plant", {})
    diff = differences(own, here)
    rec = " (reconstructed)" if prov.get("reconstructed") else ""
    if diff:
        return f"{head}; NOT the result's own plant{rec}: " + "; ".join(diff)
    return f"{head}; the result's own plant{rec}{_device_note(own, here)}"
