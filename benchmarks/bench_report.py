"""The tables `bench_step.py` prints from its result dict (timing and reporting kept apart)."""
from __future__ import annotations


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)


def _mib(x):
    return None if x is None else x / 2**20


def print_tables(res: dict) -> None:
    meta = res["meta"]
    print(f"\n# bench_step  {meta['date']}  {meta['device_kind']} ({meta['backend']}, {meta['n_devices']} dev)"
          f"  jax {meta['jax']}  mujoco {meta['mujoco']}  cpus {meta['cpu_count']}  label={meta['label']!r}")
    print(f"# {meta['command']}")
    rows = [r for r in res["rows"] if r["kind"] == "rollout"]
    if rows:
        print(f"\nfull closed-loop step, scan of {rows[0]['steps']} steps, dt {rows[0]['dt'] * 1e3:g} ms, "
              f"median of {meta['repeats']}")
        hdr = (f"{'implementation':<18} {'batch':>6} {'unroll':>6} {'compile_s':>9} {'run_s':>8} {'us/bstep':>9} {'us/envstep':>10} "
               f"{'envsteps/s':>11} {'sim s/s':>9} {'peakMiB':>8} {'kern/step':>9} {'done':>5}")
        print(hdr)
        for r in rows:
            print(f"{r.get('implementation', 'jax'):<18} {r['batch']:>6} {r['unroll']:>6} {r['compile_s']:>9.2f} {r['run_s']:>8.3f} "
                  f"{r['us_per_batched_step']:>9.1f} {r['us_per_env_step']:>10.3f} {r['env_steps_per_s']:>11.3g} "
                  f"{r['sim_s_per_wall_s']:>9.1f} {_fmt(_mib(r['peak_mem_bytes']), '8.1f'):>8} "
                  f"{_fmt(r['kernels_per_step'], '9.0f'):>9} {r['frac_done']:>5.2f}")
    st = res.get("stages") or []
    if st:
        print(f"\nstages at batch {st[0]['batch']} (scan of {st[0]['steps']} steps, unroll 1)")
        print(f"{'stage':<40} {'compile_s':>9} {'us/bstep':>9} {'us/envstep':>10} {'share':>6} {'kern/step':>9}")
        for r in st:
            print(f"{r['stage']:<40} {r['compile_s']:>9.2f} {_fmt(r.get('us_per_batched_step'), '9.1f'):>9} "
                  f"{_fmt(r.get('us_per_env_step'), '10.3f'):>10} {_fmt(r.get('share_of_full'), '6.2f'):>6} "
                  f"{_fmt(r['kernels_per_step'], '9.0f'):>9}")
    mj = res.get("mujoco_c") or []
    if mj:
        print("\nC MuJoCo, skeleton only (same MJCF), float64")
        print(f"{'method':<26} {'nthread':>7} {'nbatch':>6} {'nstep':>6} {'us/envstep':>10} {'envsteps/s':>11} "
              f"{'sim s/s':>9}")
        for r in mj:
            if "error" in r:
                print(f"{r['method']:<26} error: {r['error']}")
                continue
            print(f"{r['method']:<26} {r['nthread']:>7} {r['nbatch']:>6} {r['nstep']:>6} {r['us_per_env_step']:>10.3f} "
                  f"{r['env_steps_per_s']:>11.3g} {r['sim_s_per_wall_s']:>9.1f}")
    kc = res.get("kernels") or {}
    if kc:
        print("\nkernel-like instructions per scan step (compiled HLO of the while body; "
              f"{meta['backend']} fusion decisions)")
        for name, k in kc.items():
            if "error" in k:
                print(f"  {name}: {k['error']}")
                continue
            top = ", ".join(f"{op} {n}" for op, n in list(k["by_op"].items())[:8])
            cc = ", ".join(f"{t} {n}" for t, n in k["custom_call_targets"].items())
            print(f"  {name}: {k['kernels_per_step']:.0f}  [{top}]" + (f"  custom calls: {cc}" if cc else ""))
            print(f"      bytes written by them per step: {k['out_bytes_per_step'] / 2**10:.0f} KiB; largest: "
                  + ", ".join(f"{x['op']} {x['shape'].split('{')[0]}" for x in k["largest_outputs"][:4]))
            for nl in k["nested_loops"]:
                print(f"      nested loop {nl['body']}: trip {nl['trip_count']}, {nl['kernels_per_iter']} per iter")
    oc = res.get("one_step_cost")
    if oc and oc.get("cost"):
        c = oc["cost"]
        print("\nXLA cost analysis of one unbatched step: " + ", ".join(f"{k} {v:.4g}" for k, v in c.items()))
    if rows and mj:
        ok = [r for r in mj if "error" not in r]
        best_c = max(ok, key=lambda r: r["env_steps_per_s"]) if ok else None
        one_c = [r for r in ok if r["method"] == "mj_step(nstep) C loop"]
        best = max(rows, key=lambda r: r["env_steps_per_s"])
        if best_c:
            print(f"\nbest full step {best['env_steps_per_s']:.3g} env-steps/s (batch {best['batch']}, unroll "
                  f"{best['unroll']}) = {best['env_steps_per_s'] / best_c['env_steps_per_s']:.2f} x C MuJoCo's "
                  f"skeleton-only best ({best_c['method']}, {best_c['nthread']} thread(s))"
                  + (f", {best['env_steps_per_s'] / one_c[0]['env_steps_per_s']:.2f} x one C thread" if one_c else ""))
    if rows:
        for r in rows:
            k = r.get("kernels_per_step")
            if k and r["batch"] <= 64 and meta["backend"] != "cpu":
                print(f"launch floor at batch {r['batch']}: {k:.0f} kernels x 3-5 us = {3 * k:.0f}-{5 * k:.0f} us per "
                      f"batched step (measured {r['us_per_batched_step']:.0f})")
            elif k and r["batch"] <= 64:
                print(f"batch {r['batch']}: {k:.0f} kernel-like ops per step in the CPU HLO; if a GPU launched as many, "
                      f"at 3-5 us each: {3 * k:.0f}-{5 * k:.0f} us per batched step (run --count-kernels there)")
    if "state_bytes" in res:
        print(f"EnvState per member: {res['state_bytes']} bytes  {res['state_breakdown']}")
