"""One override mechanism: dotted paths into a config, from the CLI (``--set``), study factors,
JSON bases and ``preset(**overrides)``; nothing trains."""

import pytest

from misreward import cli, pipeline
from misreward.errors import MisrewardError
from misreward.overrides import apply
from misreward.policy.config import RLConfig
from misreward.studies.definitions import STUDIES, Block, Study, build_cells


def test_strings_are_parsed_by_the_fields_type():
    cfg = apply(pipeline.preset("quick"), {"rl.steps": "120000", "reward.hidden": "256,256,256", "reward.normalize": "false",
                                           "seeds": "0,1", "feature_sets": "full, causal", "rl.n_envs": "none",
                                           "rl.kwargs": '{"learning_starts": 100}', "online.rl_fraction": "0.5"})
    assert (cfg.rl.steps, cfg.reward.hidden, cfg.reward.normalize, cfg.seeds) == (120_000, (256, 256, 256), False, (0, 1))
    assert cfg.feature_sets == ("full", "causal") and cfg.rl.n_envs is None and cfg.rl.kwargs == {"learning_starts": 100}
    assert cfg.online.rl_fraction == 0.5 and cfg.expert.steps == 80_000  # the expert keeps the preset's
    assert apply(cfg, {"reward.hidden": "128x64"}).reward.hidden == (128, 64) and apply(cfg, {"reward.hidden": "linear"}).reward.hidden == ()


def test_objects_set_the_fields_they_name_and_instances_replace():
    paper = pipeline.preset("paper")
    merged = apply(paper, {"rl": {"steps": 5000}})
    assert merged.rl.steps == 5000 and merged.rl.chunk_steps == paper.rl.chunk_steps
    assert apply(paper, {"rl": RLConfig("ppo", 5000)}).rl == RLConfig("ppo", 5000)
    assert apply(paper, {"kl_penalty": 1}).kl_penalty == 1.0 and isinstance(apply(paper, {"kl_penalty": 1}).kl_penalty, float)
    assert pipeline.preset("quick", **{"rl.steps": 5000}).rl.steps == 5000
    # a tuple setting from Python or a JSON study: one value is a tuple of one, as the CLI's "seeds=2"
    assert apply(paper, {"seeds": 2}).seeds == (2,) and apply(paper, {"seeds": [0, 1]}).seeds == (0, 1)


@pytest.mark.parametrize("overrides, message", [
    ({"rl.stepz": 1}, "unknown setting 'rl.stepz'; known under rl: algo, steps"),
    ({"size.x": 1}, "size is a single setting"),
    ({"rl.steps": "many"}, "rl.steps must be int; got 'many'"),
    ({"rl.steps": 1.5}, "rl.steps must be an integer"),
    ({"seeds": [0, 1.5]}, "seeds must be an integer"),
    ({"rl": 5}, "rl is a group of settings"),
    ({"reward.hidden": "a,b"}, "hidden sizes must look like"),
])
def test_bad_overrides_fail_in_one_line(overrides, message):
    with pytest.raises(MisrewardError, match=message.replace("(", r"\(").replace(")", r"\)")):
        apply(pipeline.preset("quick"), overrides)


def test_cli_set_is_the_flags_and_bad_keys_fail_in_one_line(tmp_path, capsys):
    for args in (["--rl-steps", "5000", "--hidden", "64"], ["--set", "rl.steps=5000", "--set", "reward.hidden=64"]):
        assert cli.main(["run", "--preset", "quick", "--plan", "--out", str(tmp_path), *args]) == 0
    first, second = capsys.readouterr().out.split("run quick")[1:]
    assert first == second and "80,000" not in first
    assert cli.main(["run", "--preset", "quick", "--plan", "--out", str(tmp_path), "--set", "rl.stepz=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("misreward: error: unknown setting 'rl.stepz'") and "\n" not in err


def test_a_dotted_path_is_a_study_factor_and_settings_take_paths():
    study = Study("mine", "batch sizes", [Block({"reward.batch_pairs": [1, 512], "feature_set": ["full"]})])
    cells = build_cells(study, "quick", settings={"rl.steps": 5000, "reward": {"max_epochs": 5}})
    assert [c.cfg.reward.batch_pairs for c in cells] == [1, 512]
    assert {(c.cfg.rl.steps, c.cfg.reward.max_epochs) for c in cells} == {(5000, 5)}
    assert [c.factors for c in build_cells(STUDIES["klpenalty"], "quick")][1] == {"kl_penalty": 0.01, "feature_set": "full"}
    with pytest.raises(MisrewardError, match="unknown factor 'reward.nope'"):
        build_cells(Study("bad", "", [Block({"reward.nope": [1]})]), "quick")
