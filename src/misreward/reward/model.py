"""The reward model: an MLP from one step's features to a scalar reward.

A trajectory's return is the sum of its per-step rewards. Inputs are standardised with the
training data's mean and standard deviation, stored in the model so it works on raw features.
"""

from __future__ import annotations

import json
import os
import pickle
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn

from misreward.errors import MisrewardError, check

MODEL_FILE, META_FILE = "reward_model.pt", "reward_model.json"


class RewardModel(nn.Module):
    def __init__(self, feature_names: Sequence[str], hidden: Sequence[int] = (128, 64),
                 mean: np.ndarray | None = None, std: np.ndarray | None = None):
        super().__init__()
        self.feature_names = list(feature_names)
        self.hidden = [int(h) for h in hidden]
        d = len(self.feature_names)
        layers: list[nn.Module] = []
        for h in self.hidden:
            layers += [nn.Linear(d, h), nn.LeakyReLU()]
            d = h
        layers.append(nn.Linear(d, 1))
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
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        meta = {"format": "misreward.reward_model", "version": 1,
                "feature_names": self.feature_names, "hidden": self.hidden}
        fd, tmp = tempfile.mkstemp(dir=directory, suffix=".pt")
        os.close(fd)
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, directory / MODEL_FILE)
        (directory / META_FILE).write_text(json.dumps(meta, indent=2))

    @staticmethod
    def load(directory: Path) -> "RewardModel":
        directory = Path(directory)
        try:
            meta = json.loads((directory / META_FILE).read_text())
            model = RewardModel(meta["feature_names"], meta["hidden"])
            model.load_state_dict(torch.load(directory / MODEL_FILE, weights_only=True))
        except FileNotFoundError:
            raise MisrewardError(f"no reward model in {directory}; expected {META_FILE} and {MODEL_FILE} "
                                 f"(written by 'misreward reward train')") from None
        except (json.JSONDecodeError, KeyError, RuntimeError, EOFError, pickle.UnpicklingError) as e:
            raise MisrewardError(f"corrupt reward model in {directory} ({type(e).__name__}); retrain it") from None
        model.eval()
        return model
