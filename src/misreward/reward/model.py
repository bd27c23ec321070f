"""The reward model: an MLP from one step's features to a scalar reward.

A trajectory's return is the sum of its per-step rewards. Inputs are standardised with the
training data's mean and standard deviation, stored in the model so it works on raw features.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn

from misreward.artifacts import LOAD_ERRORS, StageLoadError, atomic_file, stage_file, write_json
from misreward.errors import MisrewardError, check

MODEL_FILE, META_FILE = "reward_model.pt", "reward_model.json"


class RewardModel(nn.Module):
    def __init__(self, feature_names: Sequence[str], hidden: Sequence[int] = (128, 64),
                 mean: np.ndarray | None = None, std: np.ndarray | None = None, output_bias: bool = True):
        super().__init__()
        self.feature_names = list(feature_names)
        check(all(isinstance(n, str) and n for n in self.feature_names), f"feature names must be non-empty strings; got {self.feature_names[:5]}")
        dup = sorted({n for n in self.feature_names if self.feature_names.count(n) > 1})
        check(not dup, f"duplicate feature names {dup[:5]}; give every column its own name")
        for what, v in (("mean", mean), ("std", std)):  # features near float32's range overflow the standardisation
            check(v is None or bool(np.isfinite(v).all()), f"the input standardisation's {what} is not finite: the features "
                  f"are too large (or not finite) to standardise; rescale them or train with --no-normalize")
        check(std is None or bool((np.asarray(std) > 0).all()), "the input standardisation's std must be > 0")
        self.hidden = [int(h) for h in hidden]
        d = len(self.feature_names)
        layers: list[nn.Module] = []
        for h in self.hidden:
            layers += [nn.Linear(d, h), nn.LeakyReLU()]
            d = h
        self.output_bias = bool(output_bias)  # False: the paper's network, no bias on the output layer
        layers.append(nn.Linear(d, 1, bias=self.output_bias))
        self.net = nn.Sequential(*layers)
        n = len(self.feature_names)
        self.register_buffer("mean", torch.as_tensor(np.zeros(n) if mean is None else mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(np.ones(n) if std is None else std, dtype=torch.float32))

    @property
    def in_dim(self) -> int:
        return len(self.feature_names)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Per-step reward of features ``x`` (..., D) -> (...)."""
        return self.net((x - self.mean) / self.std).squeeze(-1)

    def returns(self, features: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Trajectory returns of (N, T, D) features in one batched pass -> (N,)."""
        r = self(features)
        return (r * mask).sum(-1) if mask is not None else r.sum(-1)

    @torch.no_grad()
    def predict(self, features: np.ndarray) -> np.ndarray:
        """NumPy in, NumPy out: per-step rewards of (..., D) features."""
        features = np.asarray(features, dtype=np.float32)
        check(features.shape[-1] == self.in_dim,
              f"features have {features.shape[-1]} columns but the reward model expects {self.in_dim} "
              f"({', '.join(self.feature_names[:5])}{', ...' if self.in_dim > 5 else ''}); select the same features it was trained on")
        return self(torch.from_numpy(features)).numpy()

    # -- persistence ---------------------------------------------------------------------------
    def save(self, directory: Path) -> None:
        """Write the weights and their metadata into ``directory`` (each file atomically). To replace
        a whole model directory at once, write into ``artifacts.atomic_dir`` (as ``reward train`` does)."""
        directory = Path(directory)
        meta = {"format": "misreward.reward_model", "version": 1,
                "feature_names": self.feature_names, "hidden": self.hidden,
                **({} if self.output_bias else {"output_bias": False})}  # older files lack it: bias
        with atomic_file(directory / MODEL_FILE) as tmp:
            torch.save(self.state_dict(), tmp)
        write_json(directory / META_FILE, meta)

    @staticmethod
    def load(directory: Path) -> "RewardModel":
        directory = Path(directory)
        check(directory.is_dir(), f"{directory} is not a reward model directory (written by 'misreward reward train'); "
                                  f"pass the directory that holds {META_FILE} and {MODEL_FILE}")
        try:
            with stage_file(directory / MODEL_FILE, "the reward model"):  # a stage's: verified, moved aside if damaged
                meta = json.loads((directory / META_FILE).read_text())
                names, hidden = meta["feature_names"], meta["hidden"]
                check(isinstance(names, list) and isinstance(hidden, list) and all(isinstance(h, int) and h > 0 for h in hidden),
                      f"{META_FILE} needs a list of feature names and a list of positive hidden sizes")
                model = RewardModel(names, hidden, output_bias=meta.get("output_bias", True))
                model.load_state_dict(torch.load(directory / MODEL_FILE, weights_only=True))
        except StageLoadError:
            raise
        except FileNotFoundError:
            raise MisrewardError(f"no reward model in {directory}; expected {META_FILE} and {MODEL_FILE} "
                                 f"(written by 'misreward reward train')") from None
        except LOAD_ERRORS as e:
            raise MisrewardError(f"corrupt reward model in {directory} ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); "
                                 f"retrain it") from None
        model.eval()
        return model
