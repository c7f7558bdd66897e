"""Refined TD3 (RTD3) navigation: environments, networks, replay buffers, training and evaluation.

Training-time code. The fleet runs a trained actor through `agents.policy_api`, which needs none of it.
"""
