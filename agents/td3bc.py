"""TD3+BC (Fujimoto & Gu 2021, "A minimalist approach to offline reinforcement learning"), online with
demonstrations: TD3 whose actor loss adds a behaviour-cloning term on the demonstrator's transitions,

    actor loss = −λ · mean Q₁(s, π(s))  +  w · mean (π(s_d) − a_d)²,    λ = α / mean |Q₁(s, π(s))|,

with s from the ordinary (mixed) batch, (s_d, a_d) a batch of the same size drawn from the demonstrations
(`agents.demonstrations.DemonstrationBuffer`), α = ``bc_alpha`` (the paper's 2.5: λ normalises the critic's
scale so α alone sets the trade between value and imitation), and w the BC weight, annealed linearly from 1 at
the start of the budget to 1 − ``bc_decay`` at its end (0: the paper's constant term; 1: pure TD3 at the end, a
soft JSRL-style hand-over from the demonstrator to the agent's own critic). The critic update is TD3's.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3 import TD3
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update

from agents.demonstrations import DemonstrationBuffer

DEFAULT_BC_ALPHA = 2.5  # Fujimoto & Gu 2021, section 5


class TD3BC(TD3):
    """TD3 with the behaviour-cloning actor term of TD3+BC (module docstring); needs demonstrations."""

    def __init__(self, *args: Any, bc_alpha: float = DEFAULT_BC_ALPHA, bc_decay: float = 0.0,
                 **kwargs: Any) -> None:
        if not bc_alpha > 0.0:
            raise ValueError(f"bc_alpha must be > 0, got {bc_alpha!r}")
        if not 0.0 <= bc_decay <= 1.0:
            raise ValueError(f"bc_decay must be in [0, 1], got {bc_decay!r}")
        kwargs["replay_buffer_class"] = DemonstrationBuffer
        self.bc_alpha, self.bc_decay = float(bc_alpha), float(bc_decay)
        super().__init__(*args, **kwargs)

    def bc_weight(self) -> float:
        """w: 1 at the start of the budget, 1 − bc_decay at its end."""
        return 1.0 - self.bc_decay * (1.0 - self._current_progress_remaining)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        buffer = self.replay_buffer
        assert isinstance(buffer, DemonstrationBuffer)
        if not buffer.demonstrations:
            raise RuntimeError("TD3+BC needs demonstrations in its replay buffer (demonstrations.days > 0)")
        actor_losses, critic_losses = [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            batch = buffer.sample(batch_size, env=self._vec_normalize_env)
            critic_losses.append(self._critic_step(batch))
            if self._n_updates % self.policy_delay == 0:
                demonstrated = buffer.sample_demonstrations(batch_size, env=self._vec_normalize_env)
                actor_losses.append(self._actor_step(batch, demonstrated))
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        self.logger.record("train/bc_weight", self.bc_weight())

    def _critic_step(self, batch: ReplayBufferSamples) -> float:
        """TD3's clipped double-Q target with target-policy smoothing."""
        discounts = batch.discounts if batch.discounts is not None else self.gamma
        with th.no_grad():
            noise = batch.actions.clone().normal_(0, self.target_policy_noise)
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (self.actor_target(batch.next_observations) + noise).clamp(-1, 1)
            next_q = th.cat(self.critic_target(batch.next_observations, next_actions), dim=1)
            target = batch.rewards + (1 - batch.dones) * discounts * th.min(next_q, dim=1, keepdim=True)[0]
        loss = sum(F.mse_loss(q, target) for q in self.critic(batch.observations, batch.actions))
        assert isinstance(loss, th.Tensor)
        self.critic.optimizer.zero_grad()
        loss.backward()
        self.critic.optimizer.step()
        return float(loss.item())

    def _actor_step(self, batch: ReplayBufferSamples, demonstrated: ReplayBufferSamples) -> float:
        q = self.critic.q1_forward(batch.observations, self.actor(batch.observations))
        scale = self.bc_alpha / q.abs().mean().detach().clamp_min(1e-6)
        imitation = F.mse_loss(self.actor(demonstrated.observations), demonstrated.actions)
        loss = -scale * q.mean() + self.bc_weight() * imitation
        self.actor.optimizer.zero_grad()
        loss.backward()
        self.actor.optimizer.step()
        return float(loss.item())
