"""bc2rl: from keyboard demonstrations to a fine-tuned PPO policy."""

import bc2rl.envs  # noqa: F401  (registers the gymnasium environments)

__version__ = "0.1.0"
