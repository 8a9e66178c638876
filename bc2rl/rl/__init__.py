"""Reinforcement learning: warm start, PPO training and fine-tuning, residual PPO, and opening any trained
model (the policy network and evaluation that BC and PPO share live in :mod:`bc2rl.policy`)."""
