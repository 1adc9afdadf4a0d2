"""`neuromech robustness --isas`: the same robustness conditions under each XLA:CPU vector ISA.

XLA:CPU picks its vector ISA (and so the float32 rounding of every fused op) when the process starts,
so each ISA runs in a child process with XLA_FLAGS=--xla_cpu_max_isa=...; their reports are merged
into RESULT/robustness_isa.json and .md (docs/model.md, reproducibility across hosts).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

from experiments.progress import say
from optim import checkpoint


ISAS = ("SSE4_2", "AVX", "AVX2")
# the ISA is XLA:CPU's: the runs per ISA are of the JAX step (the fused kernel is compiled by numba for the
# host CPU whatever XLA_FLAGS say); a result found on the fused kernel is so replayed across implementations too
STEP = "jax"


def isa_rows(reports: dict[str, dict]) -> list[dict]:
    """Per ISA and condition: fraction running and on speed (from the child processes' reports)."""
    return [{"isa": isa, "condition": c["name"], "label": c["label"], "frac_running": c["frac_running"],
             "frac_on_speed": c["frac_on_speed"], "items": _items(c)}
            for isa, rep in reports.items() for c in rep["conditions"]]


def _items(c: dict) -> list[dict]:
    """Per speed (constant) or per schedule (speed change): runs and how many were on speed / in Eq. (3a)
    success, so that a speed or strategy can be counted under each ISA (experiments.paper.rows.counted)."""
    if "per_schedule" in c:
        return [{"item": r["schedule"], "n_runs": r["n_runs"], "n_on": r["n_success"]} for r in c["per_schedule"]]
    return [{"item": r["v_tgt"], "n_runs": r["n_runs"], "n_on": r["n_on_speed"]} for r in c.get("per_speed", [])]


def isa_markdown(rows: Sequence[dict], on: str = "on speed") -> str:
    lines = ["The JAX step under each XLA:CPU ISA.", "", f"| XLA:CPU ISA | condition | running | {on} |", "|---|---|---|---|"]
    lines += [f"| {r['isa']} | {r['label']} | {100 * r['frac_running']:.0f} % | {100 * r['frac_on_speed']:.0f} % |"
              for r in rows]
    return "\n".join(lines)


def run_isas(args, isas: Sequence[str], out: Path) -> list[Path]:
    """The same robustness command once per ISA in a child process (XLA:CPU picks its vector ISA at
    start-up, so it cannot change inside one process); their reports merged into robustness_isa.*."""
    reports = {}
    # --change: the speed-change report (on speed = Eq. (3a) success), robustness_change_isa.*
    stem = "robustness_change" if getattr(args, "change", False) else "robustness"
    for isa in isas:
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-m", "experiments.cli", "robustness", str(args.result), "--out", tmp,
                   "--conditions", args.conditions, "--t-sim", str(args.t_sim), "--settle", str(args.settle),
                   "--seeds", ",".join(map(str, args.seeds)), "--step", STEP]
            if args.speeds:
                cmd += ["--speeds", ",".join(map(str, args.speeds))]
            for flag, val in (("--speedmap", args.speedmap), ("--dc", args.dc)):
                if val:
                    cmd += [flag, str(val)]
            if args.no_dc:
                cmd.append("--no-dc")
            if getattr(args, "change", False):
                cmd.append("--change")
            env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_cpu_max_isa={isa}".strip()}
            say(f"[robustness] {isa}: {' '.join(cmd[1:])}")
            subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
            reports[isa] = json.loads((Path(tmp) / f"{stem}.json").read_text())
    rows = isa_rows(reports)
    checkpoint.write_json(out / f"{stem}_isa.json", {"isas": list(isas), "step": STEP, "rows": rows})
    on = "Eq. (3a) success" if getattr(args, "change", False) else "on speed"
    checkpoint.write_atomic(out / f"{stem}_isa.md", isa_markdown(rows, on) + "\n")
    print(isa_markdown(rows, on))
    return [out / f"{stem}_isa.json", out / f"{stem}_isa.md"]


