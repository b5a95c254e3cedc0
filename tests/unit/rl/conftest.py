"""RLPD tests run on one explicit torch thread: deterministic, and polite on shared cores (NOTES.md)."""

from __future__ import annotations

import pytest

from flora.rl.config import apply_threads


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    """Tests run on one explicit torch thread (deterministic, and polite on shared cores)."""
    apply_threads(1, 1)
