"""The README's Python example runs as written, and `experiments.api` records what replay scores."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def test_the_readme_api_example_runs_and_reads_joint_angles_and_ground_forces(monkeypatch, capsys):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- api-example.*?-->\s*```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(ROOT)
    scope: dict = {}
    exec(compile(block, "README.md", "exec"), scope)
    traj = scope["traj"]
    n = 2.0 / 5e-4 / 20
    assert traj.phi.shape == (n, 2, 3) and traj.grf.shape == (n, 2, 2) and abs(float(traj.t[-1]) - 2.0) < 1e-6
    assert scope["hip_deg"].shape == (n,) and np.all(np.isfinite(scope["hip_deg"]))
    assert float(traj.grf[..., 1].min()) >= 0.0  # the ground pushes, never pulls
    assert "fell: " in capsys.readouterr().out


def test_a_scenario_follows_the_results_own_settings():
    from experiments.api import load_result
    res = load_result(ROOT / "results" / "paper" / "runner_3ms")
    spec = res.scenario(v_tgt=[2.8, 3.4], t_end=12.0, seg_start=[0.0, 6.0])
    assert spec.v_tgt == (2.8, 3.4) and spec.seg_start == (0.0, 6.0) and spec.settle == res.cfg.settle
    assert spec.v_start == res.cfg.start_speed_for(spec.v_tgt) and spec.rough_seed is None
    w, dc = res.params(spec)
    assert w.shape == (2, 64) and dc.shape == (5,) and np.array_equal(w[0], w[1])  # a w result: one w throughout
