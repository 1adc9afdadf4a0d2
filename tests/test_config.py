"""Configs: every packaged TOML validates; each kind of error names the file, the key and what is allowed."""
from __future__ import annotations

from pathlib import Path

import pytest

from experiments.configs import config
from experiments.configs.config import Config, ConfigError
from experiments.configs.sections import Terrain

PAPER_CONFIGS = {"w_3ms_rough", "w_sweep", "K_search", "fig6_tracking", "smoke",
                 *(f"dc_C{i}_{d}" for i in range(1, 6) for d in ("acc", "dec"))}

MINIMAL = 'name = "t"\nsearch = "w"\nv_tgt = [3.0]\n'


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def problems(excinfo) -> dict[str, str]:
    return dict(excinfo.value.problems)


def refused(tmp_path: Path, text: str) -> dict[str, str]:
    """{key: message} of the ConfigError that loading `text` must raise."""
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, text))
    return problems(e)


def test_every_paper_search_has_a_valid_config():
    assert PAPER_CONFIGS <= set(config.available())
    for name in config.available():
        cfg = config.load(name)
        assert cfg.name == name


def test_lookup_by_name_and_by_path_give_the_same_config():
    by_name = config.load("smoke")
    by_path = config.load(config.CONFIG_DIR / "smoke.toml")
    assert by_name == by_path
    assert by_name.population == 8 and by_name.generations == 8 and by_name.t_sim == 3.0
    assert by_name.terrain.kind == "flat"


def test_unknown_config_name_lists_the_available_ones():
    with pytest.raises(ConfigError, match="no config of that name; available: .*smoke"):
        config.load("no_such_search")


def test_defaults_are_the_paper_values(tmp_path):
    cfg = config.load(write(tmp_path, MINIMAL))
    assert (cfg.population, cfg.generations, cfg.dt, cfg.v_tol) == (64, 400, 5e-4, 0.05)
    assert cfg.n_steps == 20000 and cfg.speeds == (3.0,)


def test_unknown_key_names_file_key_path_and_allowed_keys(tmp_path):
    p = write(tmp_path, MINIMAL + "populaton = 8\n")
    with pytest.raises(ConfigError) as e:
        config.load(p)
    assert str(p) in str(e.value)
    msg = problems(e)["populaton"]
    assert "unknown key" in msg and "population" in msg and "generations" in msg


def test_unknown_nested_key_lists_the_keys_of_its_table(tmp_path):
    p = write(tmp_path, MINIMAL + '[terrain]\nkind = "rough"\nseed = [1]\n')
    with pytest.raises(ConfigError) as e:
        config.load(p)
    assert problems(e)["terrain.seed"] == "unknown key; allowed keys here: amp, kind, rough_start, seeds"


def test_wrong_type_names_the_key_and_the_value(tmp_path):
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, MINIMAL + 'population = "many"\n'))
    assert "valid integer" in problems(e)["population"] and "'many'" in problems(e)["population"]


@pytest.mark.parametrize("line, key", [("seed = true", "seed"), ('population = "64"', "population"),
                                       ("generations = 10.0", "generations"), ('checkpoint_every = "5"', "checkpoint_every"),
                                       ('t_sim = "10"', "t_sim")])
def test_a_value_of_the_wrong_type_is_refused_not_converted(tmp_path, line, key):
    p = refused(tmp_path, MINIMAL + line + "\n")
    assert key in p and "valid" in p[key]


def test_nested_values_of_the_wrong_type_are_refused_but_an_integer_is_a_float(tmp_path):
    assert "terrain.seeds.0" in refused(tmp_path, MINIMAL + '[terrain]\nkind = "rough"\nseeds = [true]\n')
    assert config.load(write(tmp_path, MINIMAL + "t_sim = 10\n")).t_sim == 10.0


def test_a_toml_date_is_refused_even_where_a_string_is_expected(tmp_path):
    assert "a date is not a config value" in refused(tmp_path, MINIMAL + "description = 1979-05-27\n")["description"]


def test_out_of_range_value_states_the_allowed_range(tmp_path):
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, MINIMAL + "dt = 0.002\n"))
    assert "less than or equal to 0.0005" in problems(e)["dt"]
    msg = refused(tmp_path, MINIMAL + "dt = 4e-4\n")["dt"]  # in range, but no whole number of steps per delay
    assert "dt must divide 0.5 ms" in msg and "0.0004" in msg
    assert config.load(write(tmp_path, MINIMAL + "dt = 2.5e-4\n")).dt == 2.5e-4
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, 'name = "t"\nsearch = "w"\nv_tgt = [3.0, 12.0]\n'))
    assert "less than 10" in problems(e)["v_tgt.1"]


def test_bad_choice_lists_the_allowed_values(tmp_path):
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, 'name = "t"\nsearch = "x"\nv_tgt = [3.0]\n'))
    assert "'w', 'K' or 'dc'" in problems(e)["search"]
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, MINIMAL + '[terrain]\nkind = "hilly"\n'))
    assert "'flat' or 'rough'" in problems(e)["terrain.kind"]


def test_several_errors_are_all_reported(tmp_path):
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, MINIMAL + "population = 1\nsigma0 = -1\nfoo = 2\n"))
    assert set(problems(e)) == {"population", "sigma0", "foo"}


def test_toml_syntax_error_names_the_file(tmp_path):
    p = write(tmp_path, 'name = "t\n')
    with pytest.raises(ConfigError, match="TOML syntax error") as e:
        config.load(p)
    assert str(p) in str(e.value)


def test_t_sim_must_be_whole_steps(tmp_path):
    with pytest.raises(ConfigError, match="whole number of dt"):
        config.load(write(tmp_path, MINIMAL + "t_sim = 1.00025\n"))


def test_w_search_needs_exactly_one_of_v_tgt_or_sweep(tmp_path):
    with pytest.raises(ConfigError, match="exactly one of v_tgt"):
        config.load(write(tmp_path, 'name = "t"\nsearch = "w"\n'))
    with pytest.raises(ConfigError, match="exactly one of v_tgt"):
        config.load(write(tmp_path, MINIMAL + "[sweep]\nstart = 2.0\nstop = 3.0\nstep = 0.5\n"))


def test_sweep_expands_inclusive_of_stop():
    cfg = config.load("w_sweep")
    assert cfg.speeds[0] == 2.0 and cfg.speeds[-1] == 4.5 and len(cfg.speeds) == 26
    assert cfg.speeds[10] == 3.0 and cfg.n_search == 26


def test_schedule_needs_one_switch_per_change_and_must_end_before_t_sim(tmp_path):
    base = 'name = "t"\nsearch = "K"\nt_sim = 20.0\n[[schedule]]\nlabel = "acc"\nv_tgt = [2.4, 3.9]\n'
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, base + "t_switch = [5.0, 8.0]\n"))
    assert "t_switch needs len(v_tgt) - 1 = 1 entries" in problems(e)["schedule.0"]
    with pytest.raises(ConfigError, match=r"schedules \['acc'\] switch at or after t_sim = 20.0 s"):
        config.load(write(tmp_path, base + "t_switch = [25.0]\n"))
    assert config.load(write(tmp_path, base + "t_switch = [10.0]\n")).schedule[0].t_switch == (10.0,)


def test_dc_search_needs_strategies_and_a_K(tmp_path):
    base = ('name = "t"\nsearch = "dc"\nt_sim = 20.0\n[[schedule]]\nlabel = "acc"\nv_tgt = [2.4, 3.9]\n'
            't_switch = [10.0]\n')
    with pytest.raises(ConfigError, match=r"\[dc\] \(search, init\) is required"):
        config.load(write(tmp_path, base))
    with pytest.raises(ConfigError, match="needs init.K"):
        config.load(write(tmp_path, base + '[dc]\nsearch = ["C5"]\n'))
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, base + '[init]\nK = "k.json"\n[dc]\nsearch = ["C6"]\n'))
    assert "'C1', 'C2', 'C3', 'C4' or 'C5'" in problems(e)["dc.search.0"]
    cfg = config.load(write(tmp_path, base + '[init]\nK = "k.json"\n[dc]\nsearch = ["C5"]\ninit = [0, 0, 0, 0, 28]\n'))
    assert cfg.dc.init[4] == 28.0 and cfg.cost_kind == "change"


def test_wrong_way_constraint_is_a_positive_speed_for_speed_change_searches_only(tmp_path):
    base = ('name = "t"\nsearch = "K"\nt_sim = 20.0\n[[schedule]]\nlabel = "acc"\nv_tgt = [2.4, 3.9]\n'
            't_switch = [10.0]\n[init]\nK = "k.json"\n')
    assert config.load(write(tmp_path, base)).thresholds().constrained is False  # the paper's Eq. (3)
    th = config.load(write(tmp_path, "v_wrong_max = 0.1\n" + base)).thresholds()
    assert th.v_wrong_max == pytest.approx(0.1) and th.constrained
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, "v_wrong_max = -0.1\n" + base))
    assert "greater than 0" in problems(e)["v_wrong_max"]
    with pytest.raises(ConfigError, match="a w search runs at constant v_tgt"):
        config.load(write(tmp_path, MINIMAL + "v_wrong_max = 0.1\n"))


def test_k_search_layout_sums_acc_and_dec_and_averages_terrain_seeds():
    cfg = config.load("K_search").model_copy(update={"terrain": Terrain(kind="rough", seeds=(0, 1))})
    specs = cfg.scenario_specs()
    assert len(specs) == 1 and [s.label for s in specs[0]] == ["acc_seed0", "acc_seed1", "dec_seed0", "dec_seed1"]
    assert specs[0][0].v_tgt == (2.4, 3.9) and specs[0][0].seg_start == (0.0, 12.0)
    assert cfg.cost_weights() == (0.5, 0.5, 0.5, 0.5)


def test_w_sweep_layout_is_one_search_per_speed():
    cfg = config.load("w_sweep")
    specs = cfg.scenario_specs()
    assert len(specs) == 26 and all(len(p) == 3 for p in specs)  # three rough courses per speed
    assert specs[5][0].v_tgt == (2.5,) and [s.rough_seed for s in specs[5]] == [0, 1, 2]
    assert cfg.cost_weights() == (1.0 / 3,) * 3


def test_start_speed_v_tgt_starts_each_rollout_at_its_first_target(tmp_path):
    sweep = config.validate({**config.load("w_sweep").model_dump(), "start_speed": "v_tgt"}, "x")
    assert [p[0].v_start for p in sweep.scenario_specs()][:3] == [2.0, 2.1, 2.2]
    k = config.validate({**config.load("K_search").model_dump(), "start_speed": "v_tgt"}, "x")
    assert [s.v_start for s in k.scenario_specs()[0]] == [2.4] * 3 + [3.9] * 3  # acc, dec, each on 3 courses
    fixed = config.validate({**config.load("K_search").model_dump(), "start_speed": 3.5}, "x")
    assert {s.v_start for s in fixed.scenario_specs()[0]} == {3.5}
    # absent: the pose's 3.0 m/s, and the resolved config of an earlier run (no such key) still matches
    assert {s.v_start for s in config.load("w_3ms_rough").scenario_specs()[0]} == {3.0}
    assert config.load("w_3ms_rough").model_dump()["start_speed"] is None
    with pytest.raises(ConfigError) as e:
        config.load(write(tmp_path, MINIMAL + 'start_speed = "fast"\n'))
    assert "start_speed" in str(e.value)


def test_overrides_are_revalidated_and_name_the_command_line():
    cfg = config.override(config.load("smoke"), generations=7, population=None)
    assert cfg.generations == 7 and cfg.population == 8
    with pytest.raises(ConfigError) as e:
        config.override(cfg, population=2)
    assert e.value.source == "command line" and "greater than or equal to 4" in problems(e)["population"]


def test_configs_are_frozen():
    cfg = config.load("smoke")
    with pytest.raises(Exception, match="frozen"):
        cfg.population = 9


def test_resolved_makes_init_paths_absolute(tmp_path):
    cfg = config.load("w_sweep").resolved(tmp_path)
    assert cfg.init.w_sweep == tuple(str((tmp_path / p).resolve()) for p in ("results/paper/runner_3ms",))
    assert Config.model_validate_json(cfg.model_dump_json()) == cfg  # what config.resolved.json holds
    pooled = config.validate({**config.load("K_search").model_dump(), "init": {"w_sweep": ["a", "b"]}}, "x")
    assert pooled.resolved(tmp_path).init.w_sweep == (str(tmp_path / "a"), str(tmp_path / "b"))
