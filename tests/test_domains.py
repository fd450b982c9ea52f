"""Private ROS domains: two runs never share one, and a leftover node keeps its domain taken."""

import subprocess
import sys

import pytest

from kin_common import domains
from kin_common.domains import claim_domain, private_domain


@pytest.fixture(autouse=True)
def own_lock_dir(tmp_path, monkeypatch):
    """Domain locks of these tests' own: a test beside them (pytest -n 2) claims real domains,
    and would otherwise take the one a test frees and expects to claim again."""
    monkeypatch.setattr(domains, "LOCK_DIR", tmp_path / "domains")


def test_two_claims_get_different_domains():
    with private_domain(start=40) as a, private_domain(start=40) as b:
        assert a.domain_id != b.domain_id
    with private_domain(start=40) as c:  # both released: the first free one again
        assert c.domain_id == a.domain_id


def test_a_child_holding_the_claim_keeps_the_domain_taken_after_the_parent_lets_go():
    claim = claim_domain(start=50)
    dom = claim.domain_id
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE,
                             pass_fds=(claim.fd,))
    try:
        claim.release()  # the orchestrator is gone (or crashed); its node process lives on
        other = claim_domain(start=dom)
        assert other.domain_id != dom  # a new run cannot land on the leftover node's domain
        other.release()
    finally:
        child.communicate(b"", timeout=10)  # the leftover node ends
    again = claim_domain(start=dom)
    assert again.domain_id == dom
    again.release()


def test_a_results_folder_is_claimed_by_one_run_and_its_children(tmp_path):
    from kin_common.domains import claim_folder

    claim = claim_folder(tmp_path / "out")
    assert claim is not None
    assert claim_folder(tmp_path / "out") is None  # a second kin run on the same folder
    other = claim_folder(tmp_path / "other")
    assert other is not None
    other.release()
    assert not (tmp_path / "out").exists()  # the lock lives outside the folder
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE,
                             pass_fds=(claim.fd,))
    try:
        claim.release()  # the kin run is gone, one of its nodes is not
        assert claim_folder(tmp_path / "out", wait_s=0.3) is None
    finally:
        child.communicate(b"", timeout=10)
    again = claim_folder(tmp_path / "out" / ".." / "out")  # the same folder, spelled otherwise
    assert again is not None
    again.release()
