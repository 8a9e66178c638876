"""Behaviour cloning: a LeRobot dataset in, the actor of an SB3 PPO policy out."""
