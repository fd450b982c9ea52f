"""DDS settings Kin applies to its own processes (children and the orchestrator's nodes)."""

from __future__ import annotations

import os
from pathlib import Path

PROFILE = Path(__file__).with_name("data") / "fastdds_profile.xml"


def with_defaults(env: dict[str, str]) -> dict[str, str]:
    """UDP-only transport (no stale shared memory after a SIGKILL) and Kin's Fast DDS profile
    (frequent start-up announcements: a fresh graph matches in ~0.8 s instead of ~4 s), unless
    the user chose their own."""
    env.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(PROFILE))
    return env


def apply_to_this_process() -> None:
    with_defaults(os.environ)  # type: ignore[arg-type]
