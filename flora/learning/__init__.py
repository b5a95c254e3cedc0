"""Offline reward learning (paper section V)."""
