"""rift_agents: PyTorch planners and fine-tuning methods against the rift_env API.

The Pluto-style planner, its imitation pre-training, the RIFT loss and its baselines arrive in later
releases; this package currently exposes its version only.
"""

__version__ = "0.1.0"
