"""The Rainbow-style DQN learner, ROS-free: double Q-learning with a target network, prioritized replay's
importance weights, dueling and noisy networks, n-step returns and distributional C51 as options. Every component
can be switched off for ablations (learner_config.LearnerConfig). It learns from replay batches
(mav_explore_rl.replay) and acts on observations; training loops (`mav-explore train`, trainer_node) only feed it.

A move the mapper just refused leaves the observation almost unchanged, so a greedy policy would repeat it:
actions are masked — the last action is never chosen again right after it collided — when acting (greedy or
random) and in the bootstrap target's argmax (action_masks.allowed_actions). The environment's shield
(mav_explore_planning.shield) adds the moves the known map already shows blocked to the same mask (`allowed`).

Exploration before learning starts is uniformly random among the allowed moves (the untrained network would
act as one fixed random policy: with noisy nets, two actions 76 % / 24 % of the time and the other two never);
noisy layers draw new noise at every training decision, not only at every update.

Demonstrations (DQfD, Hester et al. 2018): transitions flagged as a teacher's add the large-margin loss
max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E), weighted by `demo_weight`, to their n-step TD loss.
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import time
import warnings

import numpy as np
import torch
import torch.nn.functional as F

from mav_explore_rl.action_masks import allowed_actions
from mav_explore_rl.learner_config import LearnerConfig, saved_learner_config
from mav_explore_rl.networks import QNetwork

# An update's phases, as `update` times them when asked: the bootstrap target's forward passes (no gradient), the
# online forward pass and the loss, the backward pass, the gradient clipping and Adam's step.
UPDATE_PHASES = ("target", "forward", "backward", "optimizer")


@contextlib.contextmanager
def _phase(phases: dict | None, name: str):
    """Adds the block's wall time in ms to phases[name] (nothing when `phases` is None)."""
    if phases is None:
        yield
        return
    start = time.perf_counter()
    try:
        yield
    finally:
        phases[name] = phases.get(name, 0.0) + (time.perf_counter() - start) * 1000.0


def linear_schedule(start: float, end: float, duration: float, step: int) -> float:
    return end if duration <= 0 else start + (end - start) * min(step / duration, 1.0)


class DQNLearner:
    def __init__(self, config: LearnerConfig, channels: int = 8, size: int = 128, device: str = "cpu",
                 seed: int = 0):
        self.config = config
        self.device = torch.device(device)
        self.shape = (channels, size)
        torch.manual_seed(seed)
        self.online = QNetwork(channels, size, extras=config.observation == "extended", dueling=config.dueling,
                               noisy=config.noisy, atoms=config.atoms, pool=config.pool, hidden=config.hidden,
                               sigma0=config.sigma0, centre=config.centre).to(self.device)
        self.target = copy.deepcopy(self.online)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=config.learning_rate, eps=1.5e-4,
                                          fused=True)  # one kernel for all parameters: ~1 ms less per update
        self.support = torch.linspace(config.v_min, config.v_max, config.atoms, device=self.device)
        self.rng = np.random.default_rng(seed)
        self.steps = 0  # environment steps seen (the schedules' clock)
        self.updates = 0
        self._traces: dict[tuple, torch.jit.ScriptModule] = {}

    # --------------------------------------------------------------------------------------------- schedules
    def epsilon(self, step: int | None = None) -> float:
        if self.config.noisy:
            return 0.0
        c = self.config
        return linear_schedule(c.exploration_initial_eps, c.exploration_final_eps,
                               c.exploration_fraction * c.total_steps, self.steps if step is None else step)

    def learning_rate(self, step: int | None = None) -> float:
        c = self.config
        return c.learning_rate * linear_schedule(1.0, c.learning_rate_final_fraction, c.total_steps,
                                                 self.steps if step is None else step)

    def beta(self, step: int | None = None) -> float:
        return linear_schedule(self.config.beta0, 1.0, self.config.total_steps, self.steps if step is None else step)

    # ----------------------------------------------------------------------------------------------- acting
    def _tensors(self, images, last_actions, collisions):
        return (torch.as_tensor(np.asarray(images), device=self.device),
                torch.as_tensor(np.asarray(last_actions, dtype=np.int64), device=self.device),
                torch.as_tensor(np.asarray(collisions, dtype=bool), device=self.device))

    def _expected(self, network: QNetwork, images, last_actions, collisions) -> torch.Tensor:
        out = network(images, last_actions, collisions)
        return out if self.config.atoms == 1 else (out.softmax(dim=2) * self.support).sum(dim=2)

    def q_values(self, images, last_actions, collisions, greedy: bool = False) -> np.ndarray:
        """(B, 4) Q-values; `greedy` uses the noisy layers' mean weights (the greedy policy; a server's, unless a request explores), otherwise
        their current noise."""
        tensors = self._tensors(images, last_actions, collisions)
        with torch.no_grad():
            return self._expected(self._traced_network(*tensors, greedy=greedy), *tensors).cpu().numpy()

    def _traced_network(self, images, last_actions, collisions, greedy: bool) -> torch.jit.ScriptModule:
        """The online network, in evaluation mode (mean weights) when `greedy`, traced once per mode and input
        shape. A decision on a batch of one or two is mostly Python walking the modules: traced, a greedy one
        takes about 40 % less (bench `policy_ms_p50`), and no switch between training and evaluation mode walks
        them at every decision. The trace shares the online network's parameters and noise buffers, so updates,
        loaded weights and new noise reach it. (torch.jit.trace is deprecated for torch.compile, which needs a
        C++ compiler here and takes seconds a shape.)"""
        key = (greedy, tuple(images.shape[1:]), images.dtype)
        if key not in self._traces:
            training = self.online.training
            self.online.train(not greedy)
            try:
                with warnings.catch_warnings():  # the trace keeps this input size's branch, as it should
                    warnings.simplefilter("ignore", torch.jit.TracerWarning)
                    warnings.simplefilter("ignore", FutureWarning)
                    self._traces[key] = torch.jit.trace(self.online, (images, last_actions, collisions),
                                                        check_trace=False)
            finally:
                self.online.train(training)
        return self._traces[key]

    def act(self, images, last_actions, collisions, greedy: bool = False, allowed=None) -> np.ndarray:
        """One action per observation: the best Q-value among the allowed moves (`allowed`: (B, 4) bool, the
        shield's; allowed_actions), or (training only) a random allowed move: every move before learning starts,
        with probability epsilon after (epsilon-greedy)."""
        mask = allowed_actions(last_actions, collisions, allowed, self.config.mask_refused)
        epsilon = 0.0 if greedy else (1.0 if self.steps < self.config.learning_starts else self.epsilon())
        # Drawn only when it can matter: greedy evaluations inside a run then leave its training stream (the
        # replay's sampling shares self.rng) as it was, so a run does not depend on how often it is evaluated.
        explore = self.rng.random(len(mask)) < epsilon if epsilon > 0 else np.zeros(len(mask), dtype=bool)
        if explore.all():
            actions = np.zeros(len(mask), dtype=np.int64)
        else:
            if self.config.noisy and not greedy:
                self.online.reset_noise()
            q = self.q_values(images, last_actions, collisions, greedy)
            q[~mask] = -np.inf
            actions = q.argmax(axis=1)
        for i in np.nonzero(explore)[0]:
            choices = np.nonzero(mask[i])[0]
            actions[i] = choices[int(self.rng.integers(len(choices)))]
        return actions

    # --------------------------------------------------------------------------------------------- learning
    def update(self, batch, phases: dict | None = None) -> dict:
        """One gradient step on a replay batch; returns the loss and the |TD errors| for the priorities. With
        `phases`, adds each phase's ms to it (UPDATE_PHASES; bench `learner`: learner_<phase>_ms)."""
        c = self.config
        images, last_actions, collisions = self._tensors(batch.observations, batch.last_actions, batch.collisions)
        next_allowed = torch.as_tensor(allowed_actions(batch.next_last_actions, batch.next_collisions,
                                                       batch.next_allowed, c.mask_refused), device=self.device)
        next_images, next_last, next_collisions = self._tensors(batch.next_observations, batch.next_last_actions,
                                                                batch.next_collisions)
        actions = torch.as_tensor(batch.actions, dtype=torch.int64, device=self.device)
        returns = torch.as_tensor(batch.returns, dtype=torch.float32, device=self.device)
        discounts = torch.as_tensor(np.where(batch.dones, 0.0, batch.discounts), dtype=torch.float32,
                                    device=self.device)
        weights = torch.as_tensor(batch.weights, dtype=torch.float32, device=self.device)
        self.online.reset_noise()
        self.target.reset_noise()
        with torch.no_grad(), _phase(phases, "target"):
            selector = self.online if c.double else self.target
            next_q = self._expected(selector, next_images, next_last, next_collisions)
            next_actions = next_q.masked_fill(~next_allowed, -torch.inf).argmax(dim=1)
            target_out = self.target(next_images, next_last, next_collisions)
        with _phase(phases, "forward"):
            out = self.online(images, last_actions, collisions)
            rows = torch.arange(len(actions), device=self.device)
            if c.atoms == 1:
                target = returns + discounts * target_out[rows, next_actions]
                chosen = out[rows, actions]
                errors = chosen - target
                losses = F.smooth_l1_loss(chosen, target, reduction="none")
                if batch.demonstrations.any():
                    losses = losses + c.demo_weight * self._margin_losses(out, actions, batch)
            else:
                target_dist = self._projected(target_out[rows, next_actions].softmax(dim=1), returns, discounts)
                log_p = out[rows, actions].log_softmax(dim=1)
                losses = -(target_dist * log_p).sum(dim=1)
                errors = losses.detach()
            loss = (weights * losses).mean()
        self.optimizer.zero_grad()
        with _phase(phases, "backward"):
            loss.backward()
        with _phase(phases, "optimizer"):
            torch.nn.utils.clip_grad_norm_(self.online.parameters(), c.max_grad_norm)
            for group in self.optimizer.param_groups:
                group["lr"] = self.learning_rate()
            self.optimizer.step()
        self.updates += 1
        return {"loss": float(loss.item()), "td_errors": errors.detach().abs().cpu().numpy()}

    def learn(self, replay, before: int) -> list[float]:
        """The updates (train_freq) and target syncs (target_update) owed for the environment steps from `before`
        to `self.steps`, on batches from `replay`, whose priorities it updates; the losses of those updates."""
        c = self.config
        if self.steps < c.learning_starts or len(replay) == 0 or len(replay) < min(c.learning_starts, c.buffer_size):
            return []
        losses = []
        for _ in range(self.steps // c.train_freq - before // c.train_freq):
            batch = replay.sample(c.batch_size, self.rng, beta=self.beta(), pool=c.pool, centre=c.centre)
            result = self.update(batch)
            replay.update_priorities(batch.indices, result["td_errors"])
            losses.append(result["loss"])
        if before // c.target_update != self.steps // c.target_update:
            self.sync_target()
        return losses

    def _margin_losses(self, q: torch.Tensor, actions: torch.Tensor, batch) -> torch.Tensor:
        """DQfD's large-margin loss per sample (0 where the action was not a teacher's); only moves allowed in
        the state compete with the teacher's."""
        c = self.config
        allowed = torch.as_tensor(allowed_actions(batch.last_actions, batch.collisions, batch.allowed,
                                                  c.mask_refused), device=self.device)
        allowed[torch.arange(len(actions), device=self.device), actions] = True
        margins = torch.full_like(q, c.demo_margin)
        margins.scatter_(1, actions[:, None], 0.0)
        best = (q + margins).masked_fill(~allowed, -torch.inf).max(dim=1).values
        chosen = q.gather(1, actions[:, None]).squeeze(1)
        demonstrations = torch.as_tensor(batch.demonstrations, device=self.device)
        return torch.where(demonstrations, best - chosen, torch.zeros_like(chosen))

    def _projected(self, probabilities: torch.Tensor, returns: torch.Tensor, discounts: torch.Tensor):
        """C51: the target distribution r + gamma^k z projected back onto the fixed support."""
        c = self.config
        delta = (c.v_max - c.v_min) / (c.atoms - 1)
        tz = (returns[:, None] + discounts[:, None] * self.support[None, :]).clamp(c.v_min, c.v_max)
        b = (tz - c.v_min) / delta
        low, high = b.floor().long(), b.ceil().long()
        projected = torch.zeros_like(probabilities)
        projected.scatter_add_(1, low, probabilities * (high.float() - b + (low == high).float()))
        projected.scatter_add_(1, high, probabilities * (b - low.float()))
        return projected

    def sync_target(self) -> None:
        self.target.load_state_dict(self.online.state_dict())

    # ------------------------------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {"config": dataclasses.asdict(self.config), "shape": self.shape, "online": self.online.state_dict(),
                "target": self.target.state_dict(), "optimizer": self.optimizer.state_dict(), "steps": self.steps,
                "updates": self.updates, "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state()}

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.steps, self.updates = int(state["steps"]), int(state["updates"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])

    @classmethod
    def from_state(cls, state: dict, device: str = "cpu") -> "DQNLearner":
        learner = cls(saved_learner_config(state["config"]), *state["shape"], device=device)
        learner.load_state_dict(state)
        return learner
