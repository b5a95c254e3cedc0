"""Reward-quality evaluation (paper section VI-A): metrics and benchmarks of reward models."""
