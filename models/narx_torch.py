"""The torch side of the NARX: the module a fitted :class:`models.narx.NarxRegressor`
exposes as ``module_`` (what the CasADi export walks and a saved model's state dict
holds) and the reference free run. Imported only when needed: torch takes about 1 s
to import, and prediction runs without it (:mod:`models.narx_fast`).
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

__all__ = ["NarxNet", "simulate_torch"]

FloatArray = NDArray[np.float64]


class NarxNet(nn.Module):
    """The static part of the NARX, ``phi_n -> y_n``: ``Sequential(Linear, Tanh, Linear)``.

    Parameters
    ----------
    n_regressors : int
        Length of the regressor ``phi`` (input delays + feedback delays).
    hidden_size : int
        Number of tanh neurons.

    Notes
    -----
    float64 throughout; ``forward`` takes ``(..., n_regressors)`` and returns
    ``(...,)``. ``net`` is the layer list the CasADi export walks.
    """

    def __init__(self, n_regressors: int, hidden_size: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(n_regressors, hidden_size, dtype=torch.float64),
            nn.Tanh(),
            nn.Linear(hidden_size, 1, dtype=torch.float64),
        )

    def forward(self, phi: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.net(phi)
        return out.squeeze(-1)

    def get_flat(self) -> FloatArray:
        """All weights as one vector, torch's parameter order."""
        return nn.utils.parameters_to_vector(self.parameters()).detach().numpy().copy()

    def set_flat(self, theta: FloatArray) -> None:
        """Set all weights from one vector (inverse of :meth:`get_flat`)."""
        nn.utils.vector_to_parameters(torch.as_tensor(np.asarray(theta, dtype=np.float64)),
                                      self.parameters())


def simulate_torch(
    module: NarxNet,
    u_n: torch.Tensor,
    y_init_n: torch.Tensor,
    input_delays: tuple[int, ...],
    feedback_delays: tuple[int, ...],
) -> torch.Tensor:
    """Reference free run with the torch module, normalized units (slow: a Python loop).

    Parameters
    ----------
    module : NarxNet
    u_n : tensor, shape (max(input_delays) + N,)
        Normalized inputs with ``max(input_delays)`` leading history samples.
    y_init_n : tensor, shape (max(feedback_delays),)
        Normalized outputs at ``k = 0 .. max_fb - 1``, returned unchanged.
    input_delays, feedback_delays : tuple of int

    Returns
    -------
    tensor, shape (N,)
        Differentiable; the tests pin the fast simulator to it.
    """
    nu = max(input_delays) if input_delays else 0
    n_fb = max(feedback_delays) if feedback_delays else 0
    n = u_n.shape[0] - nu
    ys: list[torch.Tensor] = list(y_init_n[:n_fb])
    for k in range(n_fb, n):
        parts = [u_n[nu + k - d] for d in input_delays] + [ys[k - f] for f in feedback_delays]
        ys.append(module(torch.stack(parts)))
    return torch.stack(ys)
