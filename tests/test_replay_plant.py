"""A policy replayed at constant commands (speed map, K curve, robustness) runs on the result's own plant:
the muscle substeps and the body variants travel with it, never today's defaults (docs/search.md)."""
from experiments.configs import config as config_mod
from experiments.robustness import trials
from experiments.runs import policies


def _variant():
    return config_mod.override(config_mod.load("smoke"), muscle_substeps=1, ankle_dorsiflexion_stop_deg=30.0)


def test_a_constant_speed_replay_carries_the_results_plant_keys():
    cfg = _variant()
    _, own = policies.constant_speed_rollouts([3.0], t_sim=1.0, settle=0.2, plant=cfg.plant_keys())
    assert own.plant_keys() == cfg.plant_keys()
    assert own.env_kwargs()["muscle_substeps"] == 1 and "body" in own.env_kwargs()
    _, default = policies.constant_speed_rollouts([3.0], t_sim=1.0, settle=0.2)
    assert default.plant_keys() != cfg.plant_keys()  # what the replay ran on before it carried them


def test_every_robustness_condition_records_the_plant_it_ran_on():
    cfg = _variant()
    conds = trials.default_conditions(cfg.dt, 1.0, 0.2, (1000, 1001), names=("unseen_rough", "flat", "half_dt"),
                                      plant=cfg.plant_keys())
    assert [c.as_dict()["plant"] for c in conds] == [cfg.plant_keys()] * 3
