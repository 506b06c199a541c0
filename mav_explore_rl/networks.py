"""The Q-network of the Rainbow-style DQN: a CNN torso on the stacked binary frames, dueling value/advantage heads
(thesis eq. 2.10: Q = V + A - mean A), factorised noisy linear layers (Fortunato et al., sigma0 = 0.5), and
optionally a distribution over returns (C51) instead of one value per action.

The torso sees the 128 x 128 window max-pooled by `pool` (a max keeps one-cell walls and frontiers). Measured on
the 2-core CPU (in one process, while other jobs shared the cores, so read them as ratios), a batch-32 update
(three forward passes and one backward) took 36 ms with the Nature-DQN stack on 8 x 64 x 64 (pool 2) and 20 ms
with the lean stack on 8 x 32 x 32 (pool 4, hidden 128): the default, since throughput decides how much a
2-core machine can learn. Pooling the replay's packed frames instead of the network's input, and pooling rows
before columns, brought that update to 9 ms on an idle machine; a greedy batch-1 decision takes about 0.7 ms. Inputs pooled to less than 32 cells
get a small two-layer torso (the tiny test environments). With the extended observation the head also sees the
last action (one-hot) and whether it was refused.

Two views (`centre`): the pooled window alone cannot tell a safe near-wall move from a collision (at 0.8 m cells
a 1.2 m door shows no free cell in a quarter of window alignments, and ten known rooms worlds fall apart into
ten pieces), so the centre of the window at full resolution, as many cells as the pooled view has (32 x 32:
6.4 m around the robot), is stacked beside it as more channels. The torso is the same lean one, so the cost
barely changes; pool 2 with the Nature torso would cost four times as much per update.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

ACTIONS = 4
EXTRA_FEATURES = ACTIONS + 1  # one-hot last action (all zero at an episode's start) and the collision flag


class NoisyLinear(nn.Module):
    """y = (mu_w + sigma_w * eps_w) x + mu_b + sigma_b * eps_b with factorised Gaussian noise; the mean weights
    alone in eval mode (the greedy policy)."""

    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.5):
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features).uniform_(-bound, bound))
        self.weight_sigma = nn.Parameter(torch.full((out_features, in_features), sigma0 * bound))
        self.bias_mu = nn.Parameter(torch.empty(out_features).uniform_(-bound, bound))
        self.bias_sigma = nn.Parameter(torch.full((out_features,), sigma0 * bound))
        self.register_buffer("eps_in", torch.zeros(in_features))
        self.register_buffer("eps_out", torch.zeros(out_features))
        self.reset_noise()

    @staticmethod
    def _scaled(size: int, device, generator: torch.Generator | None) -> torch.Tensor:
        x = torch.randn(size, generator=generator, device=device)
        return x.sign() * x.abs().sqrt()

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        """New noise, drawn from `generator` (one per actor: a policy server's per-actor exploration), or from
        torch's global stream when None (training)."""
        self.eps_in.copy_(self._scaled(self.eps_in.numel(), self.eps_in.device, generator))
        self.eps_out.copy_(self._scaled(self.eps_out.numel(), self.eps_out.device, generator))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return F.linear(x, self.weight_mu, self.bias_mu)
        weight = self.weight_mu + self.weight_sigma * torch.outer(self.eps_out, self.eps_in)
        return F.linear(x, weight, self.bias_mu + self.bias_sigma * self.eps_out)


def max_pool(images: torch.Tensor, k: int) -> torch.Tensor:
    """k x k max-pooling of uint8 images as maxima of strided views, rows first (each step then reads k times
    less): 0.5 ms for a batch of 32 x 8 x 128 x 128 on the 2-core CPU, against 2.1 ms for the 16 maxima of
    k x k strided views, 3.1 ms for torch's amax over a reshaped view and 4.0 ms for max_pool2d after a
    conversion to float."""
    rows = images[:, :, 0::k]
    for i in range(1, k):
        rows = torch.maximum(rows, images[:, :, i::k])
    pooled = rows[..., 0::k]
    for j in range(1, k):
        pooled = torch.maximum(pooled, rows[..., j::k])
    return pooled


def centre_crop(images: torch.Tensor, cells: int) -> torch.Tensor:
    """The `cells` x `cells` centre of the window (the robot sits in cell size // 2)."""
    low = (images.shape[-1] - cells) // 2
    return images[..., low:low + cells, low:low + cells]


def network_input(images: torch.Tensor, pool: int, centre: bool) -> torch.Tensor:
    """Full windows (B, C, size, size) -> what the torso sees: pooled, and with the centre view beside it."""
    pooled = max_pool(images, pool) if pool > 1 else images
    return torch.cat([pooled, centre_crop(images, pooled.shape[-1])], dim=1) if centre else pooled


def torso(channels: int, size: int) -> nn.Sequential:
    if size >= 64:  # the Nature-DQN stack
        return nn.Sequential(nn.Conv2d(channels, 32, 8, 4), nn.ReLU(), nn.Conv2d(32, 64, 4, 2), nn.ReLU(),
                             nn.Conv2d(64, 64, 3, 1), nn.ReLU(), nn.Flatten())
    if size >= 32:  # lean: three stride-2 layers, ~1.3 M multiply-adds per 32 x 32 sample
        return nn.Sequential(nn.Conv2d(channels, 16, 4, 2, 1), nn.ReLU(), nn.Conv2d(16, 32, 4, 2, 1), nn.ReLU(),
                             nn.Conv2d(32, 32, 3, 2, 1), nn.ReLU(), nn.Flatten())
    return nn.Sequential(nn.Conv2d(channels, 16, 3, 1, 1), nn.ReLU(), nn.Conv2d(16, 32, 3, 2, 1), nn.ReLU(),
                         nn.Flatten())


class QNetwork(nn.Module):
    def __init__(self, channels: int = 8, size: int = 128, extras: bool = False, dueling: bool = True,
                 noisy: bool = True, atoms: int = 1, pool: int = 2, hidden: int = 256, sigma0: float = 0.5,
                 centre: bool = False):
        super().__init__()
        if size % pool:
            raise ValueError(f"the window of {size} cells does not pool by {pool}")
        if centre and pool == 1:
            raise ValueError("a centre view needs a pooled view beside it (pool > 1)")
        self.size, self.pool, self.atoms, self.dueling, self.extras = size, pool, atoms, dueling, extras
        self.centre = centre
        inputs = channels * (2 if centre else 1)
        self.torso = torso(inputs, size // pool)
        with torch.no_grad():
            features = self.torso(torch.zeros(1, inputs, size // pool, size // pool)).shape[1]
        features += EXTRA_FEATURES if extras else 0

        def linear(i: int, o: int) -> nn.Module:
            return NoisyLinear(i, o, sigma0) if noisy else nn.Linear(i, o)
        self.advantage = nn.Sequential(linear(features, hidden), nn.ReLU(), linear(hidden, ACTIONS * atoms))
        self.value = nn.Sequential(linear(features, hidden), nn.ReLU(), linear(hidden, atoms)) if dueling else None

    def forward(self, images: torch.Tensor, last_actions: torch.Tensor | None = None,
                collisions: torch.Tensor | None = None) -> torch.Tensor:
        """images (B, C, H, W) uint8 0/255 -> (B, 4) Q-values, or (B, 4, atoms) logits with C51. Images of the
        window's size are pooled (and cropped) here; replay batches come already pooled (ReplayBuffer.sample)."""
        batch = images.shape[0]
        if images.shape[-1] == self.size and (self.pool > 1 or self.centre):
            images = network_input(images, self.pool, self.centre)
        features = self.torso(images.float() * (1.0 / 255.0))
        if self.extras:
            one_hot = F.one_hot((last_actions + 1).long(), ACTIONS + 1)[:, 1:].float()  # -1 (none) -> all zero
            features = torch.cat([features, one_hot, collisions.float().view(batch, 1)], dim=1)
        advantage = self.advantage(features).view(batch, ACTIONS, self.atoms)
        if self.dueling:
            out = self.value(features).view(batch, 1, self.atoms) + advantage - advantage.mean(dim=1, keepdim=True)
        else:
            out = advantage
        return out.squeeze(2) if self.atoms == 1 else out

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        for module in self.modules():
            if isinstance(module, NoisyLinear):
                module.reset_noise(generator)
