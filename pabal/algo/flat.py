"""A module's parameters as views into one contiguous tensor.

Weights and gradients then move as one array per network (one copy to load, one message on the
wire), Adam runs as one fused kernel, and the polyak update is one `lerp_`.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from torch import nn


class FlatParams:
    """Re-homes every parameter of `modules` into `self.data`, with `.grad` views into `self.grad`.

    Autograd accumulates into an existing `.grad` in place, so after `backward` the gradient of
    the whole group is `self.grad`. Never call `zero_grad(set_to_none=True)` on these modules:
    use `zero_grad()` here, which keeps the views.
    """

    def __init__(self, *modules: nn.Module | nn.Parameter) -> None:
        params = [p for m in modules for p in _params_of(m)]
        with torch.no_grad():
            self.data = torch.cat([p.detach().reshape(-1) for p in params]).requires_grad_(True)
        self.grad = torch.zeros_like(self.data)
        self.data.grad = self.grad
        offset = 0
        for p in params:
            n = p.numel()
            p.data = self.data.data[offset : offset + n].view_as(p)
            p.grad = self.grad[offset : offset + n].view_as(p)
            offset += n
        self.params = params

    def numel(self) -> int:
        return self.data.numel()

    def zero_grad(self) -> None:
        self.grad.zero_()

    @torch.no_grad()
    def load(self, values: torch.Tensor) -> None:
        """Copy a flat vector of the same size into the parameters."""
        if values.shape != self.data.shape:
            raise ValueError(f"expected {tuple(self.data.shape)} values, got {tuple(values.shape)}")
        self.data.copy_(values)


def _params_of(m: nn.Module | nn.Parameter) -> list[nn.Parameter]:
    return [m] if isinstance(m, nn.Parameter) else list(m.parameters())


def wire_tensor(a: np.ndarray) -> torch.Tensor:
    """A tensor on a decoded message's array without a copy. Such arrays are read-only views of
    the message bytes, which torch warns about; every caller only reads from them."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(a)
