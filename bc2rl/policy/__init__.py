"""What behaviour cloning and PPO share: the policy network's one definition and evaluation."""
