"""A linear probe: multinomial logistic regression on frozen features, the standard test of
what a representation carries (the features standardised, weights fitted by L-BFGS on the
whole training set, a small L2 penalty)."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch


@dataclasses.dataclass
class LinearProbe:
    mean: torch.Tensor  # [D] training features' mean and scale
    scale: torch.Tensor  # [D]
    weight: torch.Tensor  # [K, D]
    bias: torch.Tensor  # [K]

    def logits(self, x: np.ndarray) -> torch.Tensor:
        z = (torch.as_tensor(np.asarray(x, np.float32)) - self.mean) / self.scale
        return z @ self.weight.T + self.bias

    def predict(self, x: np.ndarray) -> np.ndarray:
        """int64 [N]: the most likely class of each row of `x` [N, D]."""
        with torch.no_grad():
            return self.logits(x).argmax(dim=1).numpy()


def fit_probe(x: np.ndarray, y: np.ndarray, n_classes: int, l2: float = 1e-4,
              iterations: int = 200) -> LinearProbe:
    """The probe of `n_classes` outputs fitted to features `x` [N, D] and labels `y` [N]."""
    features = torch.as_tensor(np.asarray(x, np.float32))
    labels = torch.as_tensor(np.asarray(y, np.int64))
    mean = features.mean(dim=0)
    scale = features.std(dim=0).clamp_min(1e-6)
    z = (features - mean) / scale
    weight = torch.zeros(n_classes, z.shape[1], requires_grad=True)
    bias = torch.zeros(n_classes, requires_grad=True)
    opt = torch.optim.LBFGS([weight, bias], max_iter=iterations, line_search_fn="strong_wolfe")

    def loss() -> torch.Tensor:
        opt.zero_grad()
        value = torch.nn.functional.cross_entropy(z @ weight.T + bias, labels)
        value = value + l2 * weight.pow(2).sum()
        value.backward()
        return value

    opt.step(loss)
    return LinearProbe(mean, scale, weight.detach(), bias.detach())


def accuracy(probe: LinearProbe, x: np.ndarray, y: np.ndarray) -> float:
    """Share of rows whose predicted class is `y`; NaN for no rows."""
    return float(np.mean(probe.predict(x) == y)) if len(y) else float("nan")
