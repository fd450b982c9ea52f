"""Shared fixtures. ROS isolation follows .ci/run: discovery range OFF for in-process graphs
(nodes in one Context still talk; separate Contexts and processes do not see them), LOCALHOST
for the multi-process tests, which each get a private ROS_DOMAIN_ID."""

from __future__ import annotations

import os
import tempfile

import pytest

os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="kin-roslog-"))
os.environ.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE",
                      os.path.join(os.path.dirname(__file__), "..", "src", "kin_common", "data", "fastdds_profile.xml"))
os.environ.pop("ROS_LOCALHOST_ONLY", None)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")


@pytest.fixture
def ros(request):
    """A RosHarness with its own Context on a claimed domain; shut down after the test.

    In a test that also asks for `graph_env`, the harness joins that private domain so its
    nodes talk to the test's node processes."""
    from kin_common.domains import claim_domain
    from kin_common.testing import RosHarness

    claim = None
    if "graph_env" in request.fixturenames:
        domain = int(request.getfixturevalue("graph_env")["ROS_DOMAIN_ID"])
    else:
        claim = claim_domain(int(os.environ.get("ROS_DOMAIN_ID", "1")))
        domain = claim.domain_id
    harness = RosHarness(domain)
    try:
        yield harness
    finally:
        harness.shutdown()
        if claim is not None:
            claim.release()


@pytest.fixture
def graph_env(monkeypatch):
    """Environment for tests whose nodes are separate OS processes: LOCALHOST discovery on a
    private domain. Yields the env dict to pass to child processes (and the test's own nodes)."""
    from kin_common.domains import claim_domain

    claim = claim_domain(int(os.environ.get("ROS_DOMAIN_ID", "1")))
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(claim.domain_id)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(claim.domain_id))
    try:
        yield env
    finally:
        claim.release()


def pytest_sessionfinish(session, exitstatus):
    """The fault tests SIGKILL node processes, and with LOCALHOST discovery each one had a Fast
    DDS shared-memory segment: removed here once nobody holds them (kin_common.dds)."""
    from kin_common.dds import clean_stale_shm

    clean_stale_shm(min_age_s=5.0)


def pytest_collection_modifyitems(config, items):
    """The soak first: it takes about a quarter of the suite's time, mostly waiting on lockstep
    round trips, so with `-n 2` (make test) it runs beside everything else instead of last."""
    items.sort(key=lambda item: 0 if item.nodeid.startswith("tests/test_soak.py") else 1)
