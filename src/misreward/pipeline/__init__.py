"""The spine: expert -> noise-injected trajectories -> teacher labels -> reward model -> PREF and
GT policies -> evaluation -> Table 1. Each stage is a cached directory under ``root`` (see
``artifacts``), so reruns and other runs reuse finished experts, datasets, rewards and policies.

- ``config``: ``PipelineConfig``, the presets, and every stage's config from configs alone (set
  any of a config's settings by dotted path with ``misreward.overrides``);
- ``graph``: the stage graph of a run, the only place it is written;
- ``stages``: the builders; ``online``: the appendix's online rounds;
- ``run``: executes a graph (``run(cfg, root, name)``); ``plan``: what a graph still has to train.
"""

from misreward.pipeline.config import (CHECKPOINTS, DATA_SOURCES, DISCRIMINATOR_TRAJECTORIES, PRESETS, RECIPE_PRESETS,
                                       SPLITS, OnlineConfig, PipelineConfig, check_run, check_variants, dataset_config,
                                       discriminator_config, evaluation_config, policy_config, preset, preset_names,
                                       reward_config, round_config)
from misreward.pipeline.graph import graph
from misreward.pipeline.run import run
from misreward.pipeline.stages import (dataset_stage, discriminator_stage, evaluation_stage, policy_stage,
                                       preference_set, reward_stage, stage_policy)

__all__ = ["CHECKPOINTS", "DATA_SOURCES", "DISCRIMINATOR_TRAJECTORIES", "PRESETS", "RECIPE_PRESETS", "SPLITS",
           "OnlineConfig", "PipelineConfig", "check_run", "check_variants", "dataset_config", "dataset_stage",
           "discriminator_config", "discriminator_stage", "evaluation_config", "evaluation_stage", "graph",
           "policy_config", "policy_stage", "preference_set", "preset", "preset_names", "reward_config",
           "reward_stage", "round_config", "run", "stage_policy"]
