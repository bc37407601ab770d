"""K member networks of the same shape, stored as stacked parameters and run in one batched call.

:class:`StackedLinear` holds ``weight (K, in, out)`` and ``bias (K, out)``; :class:`StackedMLP` chains them. Inputs
put the member on the second-to-last axis, ``(..., K, in) -> (..., K, out)``: row ``[..., k, :]`` is answered by
member k. That is the layout of an agent-grouped VecEnv (``(copies, N, obs)``, agent k of each copy) and of SB3's
rollout buffer (``(n_steps, n_envs, obs)``, learner k), so per-agent actors and per-learner critics need no gather.
Every layer is one ``torch.baddbmm`` over the members, with no Python loop over them, and the module is a pure
function of its parameters (``torch.func.functional_call``, ``vjp`` and ``vmap`` work on it).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Sequence

import torch as th
from torch import nn

from sb3_lapg.validation import check_int, check_real, short


class StackedLinear(nn.Module):
    """K independent affine maps ``y_k = x_k W_k + b_k``, computed together.

    :param n_members: K.
    :param in_features: input width of every member.
    :param out_features: output width of every member.
    """

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n_members = check_int("n_members", n_members, 1)
        self.in_features = check_int("in_features", in_features, 1)
        self.out_features = check_int("out_features", out_features, 1)
        self.weight = nn.Parameter(th.empty(self.n_members, self.in_features, self.out_features))
        self.bias = nn.Parameter(th.empty(self.n_members, self.out_features))
        self.reset_parameters()

    def reset_parameters(self, gain: float | None = None) -> None:
        """Initialise every member as its own layer would be.

        :param gain: ``None``: ``torch.nn.Linear``'s default (weight and bias uniform in ±1/√in); a number: an
            orthogonal weight of that gain per member and a zero bias (SB3's ``ortho_init``).
        """
        with th.no_grad():
            if gain is None:
                bound = 1.0 / math.sqrt(self.in_features)
                self.weight.uniform_(-bound, bound)
                self.bias.uniform_(-bound, bound)
                return
            gain = check_real("gain", gain, 0.0, low_open=True)
            for member in self.weight:  # (in, out); orthogonalise the (out, in) matrix an nn.Linear would hold
                nn.init.orthogonal_(member.T, gain=gain)
            self.bias.zero_()

    def forward(self, x: th.Tensor) -> th.Tensor:
        """``(K, B, in) -> (K, B, out)``: member k maps the rows ``x[k]``."""
        return th.baddbmm(self.bias.unsqueeze(1), x, self.weight)

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, in_features={self.in_features}, out_features={self.out_features}"


class StackedMLP(nn.Module):
    """K multi-layer perceptrons of the same widths, ``(..., K, in) -> (..., K, out)`` in one call per layer.

    The activation follows every layer but the last (the last is linear, as an output head).

    :param n_members: K.
    :param in_features: input width.
    :param widths: the output width of each layer, the last one included (``[64, 64, 5]``: two hidden layers and
        a 5-wide output).
    :param activation_fn: activation class for the hidden layers.
    """

    def __init__(
        self,
        n_members: int,
        in_features: int,
        widths: Sequence[int],
        activation_fn: type[nn.Module] = nn.Tanh,
    ) -> None:
        super().__init__()
        widths = list(widths)
        if not widths:
            raise ValueError(f"widths={short(widths)} is invalid: give at least the output width")
        dims = [check_int("in_features", in_features, 1)]
        dims += [check_int(f"widths[{i}]", w, 1) for i, w in enumerate(widths)]
        self.n_members = check_int("n_members", n_members, 1)
        self.layers = nn.ModuleList(StackedLinear(self.n_members, a, b) for a, b in itertools.pairwise(dims))
        self.activation = activation_fn()
        self.in_features, self.out_features = dims[0], dims[-1]

    def reset_parameters(self, hidden_gain: float | None = None, output_gain: float | None = None) -> None:
        """Re-initialise (see :meth:`StackedLinear.reset_parameters`): hidden layers with ``hidden_gain``, the last
        with ``output_gain``."""
        for i, layer in enumerate(self.layers):
            layer.reset_parameters(output_gain if i == len(self.layers) - 1 else hidden_gain)

    def forward(self, x: th.Tensor) -> th.Tensor:
        """``(..., K, in) -> (..., K, out)``; row ``[..., k, :]`` goes through member k."""
        if x.dim() < 2 or x.shape[-2:] != (self.n_members, self.in_features):
            raise ValueError(
                f"StackedMLP input of shape {tuple(x.shape)}: expected (..., {self.n_members}, {self.in_features}) "
                "(member on the second-to-last axis)"
            )
        batch = x.shape[:-2]
        h = x.movedim(-2, 0).reshape(self.n_members, -1, self.in_features)  # (K, B, in)
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < len(self.layers) - 1:
                h = self.activation(h)
        return h.reshape(self.n_members, *batch, self.out_features).movedim(0, -2)

    def backprop_rows(
        self, x: th.Tensor, output_grad: Callable[[th.Tensor], th.Tensor]
    ) -> tuple[th.Tensor, list[th.Tensor], list[th.Tensor]]:
        """One forward and one backward pass for a per-row objective f_r, keeping what its gradients are made of.

        Rows do not interact, so ∂(Σ_r f_r)/∂z_l[r] = ∂f_r/∂z_l[r] for every layer's pre-activation z_l: one
        backward pass gives every row's backpropagated signal, and ∇_θ Σ_r w_r f_r for ANY row weights w is a
        contraction of these (:func:`weighted_layer_gradients`), however many weightings there are.

        :param x: ``(K, B, in)``, member-first.
        :param output_grad: maps the output ``(K, B, out)`` to ∂f_r/∂output ``(K, B, out)``.
        :return: the output ``(K, B, out)``, each layer's input ``(K, B, in_l)`` and ∂f_r/∂z_l ``(K, B, out_l)``.
        """
        return backprop_rows_at([layer.weight for layer in self.layers], [layer.bias for layer in self.layers],
                                self.activation, x, output_grad)


def backprop_rows_at(
    weights: Sequence[th.Tensor], biases: Sequence[th.Tensor], activation: Callable[[th.Tensor], th.Tensor],
    x: th.Tensor, output_grad: Callable[[th.Tensor], th.Tensor],
) -> tuple[th.Tensor, list[th.Tensor], list[th.Tensor]]:
    """:meth:`StackedMLP.backprop_rows` for the layers ``weights[l] (K, in_l, out_l)``, ``biases[l] (K, out_l)``
    given as tensors: any K parameter sets of one layout, e.g. one network per (learner, agent) pair, each at its
    learner's own parameters (the same-sample gradient at θ̂_m, :mod:`sb3_lapg.common.joint_gradients`)."""
    with th.enable_grad():
        h = x.detach().requires_grad_(True)
        inputs, pre = [], []
        for i, (weight, bias) in enumerate(zip(weights, biases, strict=True)):
            inputs.append(h.detach())
            z = th.baddbmm(bias.detach().unsqueeze(1), h, weight.detach())
            pre.append(z)
            h = activation(z) if i < len(weights) - 1 else z
        out = h.detach()
        g_out = output_grad(out)
        deltas = list(th.autograd.grad(h, pre[:-1], g_out)) if len(pre) > 1 else []
    return out, inputs, [*deltas, g_out]


def weighted_layer_gradients(
    inputs: th.Tensor, deltas: th.Tensor, weights: th.Tensor, max_chunk: int = 1 << 24
) -> tuple[th.Tensor, th.Tensor]:
    """∇ of Σ_r w_r f_r w.r.t. one :class:`StackedLinear`'s weight and bias, for many weightings at once.

    With ``x`` the layer's input and ``δ`` = ∂f_r/∂(its output) of each row (from :meth:`StackedMLP.backprop_rows`),
    ``∇W_k = Σ_r w_r x_r δ_rᵀ`` and ``∇b_k = Σ_r w_r δ_r``, summed within each group.

    :param inputs: ``(K, G, L, in)``: G groups of L rows per member.
    :param deltas: ``(K, G, L, out)``.
    :param weights: ``(K, G, L, W)``: W weightings of every row (zero on padding).
    :param max_chunk: bound on the entries of the weighted intermediate, to bound memory.
    :return: ``(G, W, K, in, out)`` and ``(G, W, K, out)``.
    """
    k, g, length, n_in = inputs.shape
    n_out, n_w = deltas.shape[-1], weights.shape[-1]
    bias = th.einsum("kglw,kglo->gwko", weights, deltas)
    flat_x = inputs.reshape(k * g, length, n_in)
    flat_d = deltas.reshape(k * g, length, n_out)
    flat_w = weights.reshape(k * g, length, n_w).contiguous()  # an expanded view: the products below stay dense
    scale_out = n_out <= n_in  # weight the narrower side: the intermediate is (batch, rows, W × min(in, out))
    width = n_w * (n_out if scale_out else n_in)
    rows = max(1, min(length, max_chunk // max(1, k * g * width)))
    batch = max(1, min(k * g, max_chunk // max(1, rows * width)))
    out = th.zeros(k * g, n_in, n_w, n_out, dtype=inputs.dtype, device=inputs.device)
    for b0 in range(0, k * g, batch):
        for r0 in range(0, length, rows):
            x = flat_x[b0 : b0 + batch, r0 : r0 + rows]
            d = flat_d[b0 : b0 + batch, r0 : r0 + rows]
            w = flat_w[b0 : b0 + batch, r0 : r0 + rows]
            if scale_out:
                wd = (w.unsqueeze(-1) * d.unsqueeze(-2)).flatten(-2)  # (b, r, W × out)
                out[b0 : b0 + batch] += th.bmm(x.transpose(1, 2), wd).reshape(-1, n_in, n_w, n_out)
            else:
                wx = (w.unsqueeze(-1) * x.unsqueeze(-2)).flatten(-2)  # (b, r, W × in)
                out[b0 : b0 + batch] += th.bmm(wx.transpose(1, 2), d).reshape(-1, n_w, n_in, n_out).transpose(1, 2)
    weight = out.reshape(k, g, n_in, n_w, n_out).permute(1, 3, 0, 2, 4)
    return weight, bias


def member_indices(parameters: Iterable[th.Tensor], member: int, n_members: int) -> th.Tensor:
    """Positions of member ``member``'s entries in the concatenation of the flattened ``parameters``.

    Every parameter must be stacked over the members on its first axis (as :class:`StackedLinear`'s are); member
    k's share of a parameter is then the k-th contiguous block of its flattened entries. Use it to read an agent's
    (or a learner's) block out of a flat θ or gradient laid out in ``named_parameters()`` order.

    :param parameters: the stacked parameters, in the order of the flat vector.
    :param member: k, in ``[0, n_members)``.
    :param n_members: K.
    """
    member = check_int("member", member, 0, n_members - 1)
    out, offset = [], 0
    for p in parameters:
        if p.dim() == 0 or p.shape[0] != n_members:
            raise ValueError(f"a parameter of shape {tuple(p.shape)} is not stacked over {n_members} members")
        per_member = p.numel() // n_members
        out.append(th.arange(offset + member * per_member, offset + (member + 1) * per_member))
        offset += p.numel()
    return th.cat(out) if out else th.zeros(0, dtype=th.long)
