"""Gradients of a latent model's public predictions, for training policies through the model.

The model contract (``dynamics(x, u) -> (mean, var)``, ``decode(X, ee) -> (mean, var)``) returns
values without an autograd graph, and it is the only thing every model implements. A policy
trained by back-propagation through a rollout needs the Jacobians of those maps with respect to
their inputs, so :func:`differentiable` wraps any such map in a :class:`torch.autograd.Function`
whose backward pass uses **central finite differences** of the same public call: for inputs with
n columns in all, one forward call on ``B · (1 + 2n)`` rows gives the values and every Jacobian
``∂out/∂in`` [B, m, n] at once. With step ``h`` (per column ``h · (1 + |value|)``) the truncation
error is O(h²) and the round-off O(ε/h): at the default ``h = 1e-4`` both lie near 1e-8 relative
for maps that are smooth on a scale ≫ h, as GP means and variances with length scales ≫ 1e-4 are.

Gradients flow to the inputs only (the model's parameters are fixed), which is what policy
training needs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch

from agents.common.contracts import ClothModelLike

DEFAULT_STEP = 1e-4

Map = Callable[..., Sequence[torch.Tensor]]


class _FiniteDifference(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, fn: Map, step: float, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        values, jacobians = values_and_jacobians(fn, inputs, step)
        ctx.jacobians = jacobians  # jacobians[j][i]: [B, m_j, n_i]
        return tuple(values)

    @staticmethod
    def backward(ctx: Any, *grads: torch.Tensor) -> tuple[Any, ...]:
        jacobians = ctx.jacobians
        n_inputs = len(jacobians[0])
        out: list[torch.Tensor | None] = []
        for i in range(n_inputs):
            total = None
            for j, g in enumerate(grads):
                if g is None:
                    continue
                term = torch.einsum("bm,bmn->bn", g.to(jacobians[j][i].dtype), jacobians[j][i])
                total = term if total is None else total + term
            out.append(total)
        return (None, None, *out)


def values_and_jacobians(fn: Map, inputs: Sequence[torch.Tensor], step: float = DEFAULT_STEP
                         ) -> tuple[list[torch.Tensor], list[list[torch.Tensor]]]:
    """``fn(*inputs)`` and its central-difference Jacobians, from ONE call on stacked rows.

    ``inputs``: tensors [B, n_i] (float64); ``fn`` returns tensors [B, m_j]. Returns
    ``(values [B, m_j] per output, jacobians[j][i] [B, m_j, n_i])``.
    """
    inputs = [x.detach().to(torch.float64) for x in inputs]
    B = inputs[0].shape[0]
    widths = [x.shape[1] for x in inputs]
    n = sum(widths)
    stacked = [x.repeat(1 + 2 * n, 1) for x in inputs]  # block 0: the point; then ± each column
    steps: list[torch.Tensor] = []
    column = 0
    for i, x in enumerate(inputs):
        for k in range(widths[i]):
            h = step * (1.0 + x[:, k].abs())
            plus, minus = 1 + 2 * column, 2 + 2 * column
            stacked[i][plus * B:(plus + 1) * B, k] += h
            stacked[i][minus * B:(minus + 1) * B, k] -= h
            steps.append(h)
            column += 1
    outputs = [torch.as_tensor(o, dtype=torch.float64) for o in fn(*stacked)]
    values = [o[:B] for o in outputs]
    jacobians: list[list[torch.Tensor]] = []
    for o in outputs:
        blocks = o.reshape(1 + 2 * n, B, -1)
        columns = [(blocks[1 + 2 * c] - blocks[2 + 2 * c]) / (2.0 * steps[c])[:, None] for c in range(n)]
        full = torch.stack(columns, dim=-1)  # [B, m, n]
        per_input, start = [], 0
        for w in widths:
            per_input.append(full[..., start:start + w])
            start += w
        jacobians.append(per_input)
    return values, jacobians


def differentiable(fn: Map, step: float = DEFAULT_STEP) -> Callable[..., tuple[torch.Tensor, ...]]:
    """``fn`` (tensors [B, n_i] -> tensors [B, m_j], no graph) as a map that autograd can differentiate
    with respect to its inputs (central finite differences of ``fn``; see the module docstring)."""
    if not (isinstance(step, float) and 0 < step < 1):
        raise ValueError(f"step must be a float in (0, 1), got {step!r}")

    def call(*inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if not any(x.requires_grad for x in inputs):
            return tuple(torch.as_tensor(o, dtype=torch.float64) for o in fn(*inputs))
        return _FiniteDifference.apply(fn, step, *inputs)

    return call


class ModelSteps:
    """A cloth model's latent step and decoder with autograd through their inputs.

    ``dynamics(x [B, d], u [B, E]) -> (mean, var)`` and ``decode(X [B, d], ee [B, 3]) -> (mean [B, D],
    var [B, D])``, float64, any model of the contract (:class:`agents.ClothModel` with any inner model).
    """

    def __init__(self, model: ClothModelLike, step: float = DEFAULT_STEP) -> None:
        self.model = model
        self.dynamics = differentiable(lambda x, u: model.dynamics(x, u), step)
        self.decode = differentiable(lambda X, ee: model.decode(X, ee), step)
