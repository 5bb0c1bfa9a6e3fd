"""Policies that need no training: simple reactive baselines."""

from plume_rl.policies.baselines import RandomHeadingPolicy, UpflowPolicy

__all__ = ["RandomHeadingPolicy", "UpflowPolicy"]
