"""The shared policy definition, warm start, PPO training and fine-tuning, evaluation, comparisons."""
