#!/usr/bin/env python
"""Markdown rows of the fused kernel's benchmarks for RESULTS.md, from the committed JSON files
(`bench_step.py --backend fused ... --out`, `fused_ab.py --out`, `fused_profile.py --out`): generated, not retyped.

    python benchmarks/fused_report.py benchmarks/data/fused_cpu_2026-12-22.json benchmarks/data/fused_ab_2026-12-22.json
    python benchmarks/fused_report.py --changes BEFORE1.json AFTER1.json BEFORE2.json AFTER2.json ... KERNELS_AB.json ...
"""
from __future__ import annotations

import json
import sys


def bench_rows(d: dict) -> list[str]:
    m = d["meta"]
    host = f"{m.get('cpu_model')} ({m['cpu_count']} cores, load {m['loadavg_at_start'][0]:.1f} at the start)"
    where = f"{m['device_kind']}, host {host}" if m.get("backend") == "gpu" else host
    out = [f"{m['date']}, {where}, jax {m['jax']}, numba {m.get('numba')}, {m['steps']}-step calls, median of {m['repeats']}. "
           f"Command: `{m['command']}`", "",
           "| implementation | batch | µs per batched step | µs per env-step | simulated s / wall s | members fallen |",
           "|---|---|---|---|---|---|"]
    for r in d["rows"]:
        if "error" in r:
            out.append(f"| {r.get('implementation')} | {r['batch']} | error: {r['error'][:80]} | | | |")
            continue
        out.append(f"| {r.get('implementation', 'jax')} | {r['batch']} | {r['us_per_batched_step']:.1f} | "
                   f"{r['us_per_env_step']:.2f} | {r['sim_s_per_wall_s']:.1f} | {r['frac_done']:.2f} |")
    return out


def ab_rows(d: dict) -> list[str]:
    m = d["meta"]
    src = f", kernel {m['kernel_source']}" if "kernel_source" in m else ""
    out = [f"{m['date']}, {m['cpu_model']} ({m['cpu_count']} cores, load {m['loadavg_at_start'][0]:.1f} at the start, "
           f"{m['loadavg_at_end'][0]:.1f} at the end), jax {m['jax']}, numba {m['numba']} ({m['numba_threads']} threads){src}, "
           f"{m['pairs']} interleaved pairs of {m['steps']}-step calls, medians. Command: `{m['command']}`", ""]
    cpu = all("fused_cpu_us_per_env_step" in r for r in d["rows"])
    if cpu:
        out += ["| batch | JAX µs per env-step | fused µs per env-step | JAX / fused | fused simulated s / wall s "
                "| JAX CPU µs per env-step | fused CPU µs per env-step | JAX / fused, CPU |", "|---|---|---|---|---|---|---|---|"]
    else:
        out += ["| batch | JAX µs per env-step | fused µs per env-step | JAX / fused | fused simulated s / wall s |",
                "|---|---|---|---|---|"]
    for r in d["rows"]:
        row = (f"| {r['batch']} | {r['jax_us_per_env_step']:.2f} | {r['fused_us_per_env_step']:.2f} | "
               f"{r['speedup']:.2f} | {r['fused_sim_s_per_wall_s']:.1f} |")
        if cpu:
            row += (f" {r['jax_cpu_us_per_env_step']:.2f} | {r['fused_cpu_us_per_env_step']:.2f} | "
                    f"{r['jax_cpu_us_per_env_step'] / r['fused_cpu_us_per_env_step']:.2f} |")
        out.append(row)
    return out


def profile_rows(d: dict) -> list[str]:
    m = d["meta"]
    start = f"load {m['loadavg_at_start'][0]:.1f} at the start, " if m.get("loadavg_at_start") else "load "
    out = [f"{m['date']}, {m['cpu_model']} ({m['cpu_count']} cores, {start}"
           f"{m['loadavg_at_end'][0]:.1f} at the end), numba {m['numba']} ({m['numba_threads']} thread), kernel "
           f"{m.get('kernel_source', 'unknown')}, batch {m['batch']}, {m['steps']}-step calls, {m['rounds']} interleaved "
           f"rounds, each part run {m['repeat']} extra times; CPU time. Command: `{m['command']}`", "",
           f"| part | CPU µs per env-step | share of {d['total_us_per_env_step']:.2f} µs |", "|---|---|---|"]
    for r in d["rows"]:
        out.append(f"| {r['part']} | {r['us_per_env_step']:.2f} | {100 * r['frac']:.0f} % |")
    return out


def change_rows(changes: list) -> list[str]:
    """One row per change and batch. A change is a (before, after) pair of `fused_ab.py` runs made back
    to back: the fused kernel's CPU time per env-step before and after, and the wall-time ratio to the
    JAX step in each run (the JAX step is the same in both: it carries the load of the moment); or one
    `fused_ab.py --kernels before,after` run: both kernels interleaved in one run, the ratio the median
    of the pairs' ratios (no JAX step in that run)."""
    out = ["| change (kernel after) | batch | load (start of each run) | fused CPU µs per env-step, before → after "
           "(median, and the range over the calls) | CPU after / before | JAX / fused (wall), before → after |",
           "|---|---|---|---|---|---|"]

    def us(d, r, key):
        return [x / (r["batch"] * d["meta"]["steps"]) * 1e6 for x in r[key]]

    def spread(med, xs):
        return f"{med:.2f} ({min(xs):.2f}-{max(xs):.2f})"
    for ch in changes:
        if isinstance(ch, dict):  # one interleaved run of both kernels
            d = ch
            for r in d["rows"]:
                cpu = (f"{spread(r['a_cpu_us_per_env_step'], us(d, r, 'a_cpu_s_all'))} → "
                       f"{spread(r['b_cpu_us_per_env_step'], us(d, r, 'b_cpu_s_all'))}")
                out.append(f"| {d['meta']['kernel_b']} | {r['batch']} | {d['meta']['loadavg_at_start'][0]:.1f} (one run) | "
                           f"{cpu} | {r['b_over_a_cpu_median_of_pairs']:.2f} (median of {d['meta']['pairs']} pairs) | "
                           "not in the run |")
            continue
        a, b = ch
        for ra, rb in zip(a["rows"], b["rows"]):
            ca, cb = ra.get("fused_cpu_us_per_env_step"), rb.get("fused_cpu_us_per_env_step")
            cpu = (f"{spread(ca, us(a, ra, 'fused_cpu_s_all'))} → {spread(cb, us(b, rb, 'fused_cpu_s_all'))}"
                   if ca and cb else "not recorded")
            ratio = f"{cb / ca:.2f}" if ca and cb else ""
            out.append(f"| {b['meta'].get('kernel_source', '?')} | {ra['batch']} | {a['meta']['loadavg_at_start'][0]:.1f}, "
                       f"{b['meta']['loadavg_at_start'][0]:.1f} | {cpu} | {ratio} | {ra['speedup']:.2f} → {rb['speedup']:.2f} |")
    return out


def _changes(ds: list[dict]) -> list:
    """--changes' files in order: a `--kernels` run is one change, other runs pair up (before, after)."""
    out, i = [], 0
    while i < len(ds):
        if "kernel_a" in ds[i]["meta"]:
            out.append(ds[i])
            i += 1
        else:
            out.append((ds[i], ds[i + 1]))
            i += 2
    return out


def main(paths: list[str]) -> int:
    if paths[:1] == ["--changes"]:  # --changes before1 after1 before2 after2 ... (or one --kernels run each)
        ds = [json.load(open(p)) for p in paths[1:]]
        print("\n".join(change_rows(_changes(ds))))
        return 0
    for p in paths:
        d = json.load(open(p))
        kind = ab_rows if "pairs" in d["meta"] else (profile_rows if "repeat" in d["meta"] else bench_rows)
        print("\n".join(kind(d)))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
