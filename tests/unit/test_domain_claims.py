"""claim_domain_id: concurrent runs on one machine never share a ROS domain."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from launch_scripts import environment as env


@pytest.fixture
def lock_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(env, "DOMAIN_LOCK_DIR", tmp_path / "domains")
    monkeypatch.setattr(env, "_claimed", {})
    return tmp_path / "domains"


def test_claims_in_one_process_are_distinct_and_a_released_one_is_claimed_again(lock_dir: Path) -> None:
    a = env.claim_domain_id(5)
    b = env.claim_domain_id(5)
    assert a == env.private_domain_id(5) and b != a
    env.release_domain_id(a)
    assert env.claim_domain_id(5) == a
    env.release_domain_id(12345)  # never claimed: nothing happens


def test_a_domain_another_process_holds_is_skipped_until_that_process_exits(lock_dir: Path) -> None:
    wanted = env.private_domain_id(7)
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from launch_scripts import environment as env
        env.DOMAIN_LOCK_DIR = Path({str(lock_dir)!r})
        print(env.claim_domain_id(7), flush=True)
        sys.stdin.readline()
        """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[2])
    try:
        assert int(holder.stdout.readline()) == wanted
        other = env.claim_domain_id(7)
        assert other != wanted
        env.release_domain_id(other)
    finally:
        holder.communicate("\n", timeout=10)
    assert env.claim_domain_id(7) == wanted  # the holder's exit dropped its lock


def test_all_domains_held_is_a_clear_error(lock_dir: Path) -> None:
    span = env.MAX_PRIVATE_DOMAIN - env.MIN_PRIVATE_DOMAIN + 1
    for _ in range(span):
        env.claim_domain_id()
    with pytest.raises(RuntimeError, match=r"all ROS domains 1\.\.100 are held"):
        env.claim_domain_id()
    for domain in list(env._claimed):
        env.release_domain_id(domain)
