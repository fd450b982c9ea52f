"""Kin across two "hosts": a simulator in network namespace A, a lockstep client in namespace
B, joined only by a veth pair (kin_bringup.netns). Every discovery configuration documented in
docs/multi_host.md is exercised, plus a negative control proving the link is really the only
path (LOCALHOST discovery without peers must not find the other side)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kin_bringup import netns
from kin_bringup.process import ros_args
from kin_sim.arm import load_arm

pytestmark = [pytest.mark.ros, pytest.mark.multiprocess, pytest.mark.slow]

ARM = str(Path("configs/arms/three_link_source.yaml").resolve())
COUNT = 20
_OK, _WHY = netns.available()
requires_netns = pytest.mark.skipif(not _OK, reason=f"network namespaces unavailable: {_WHY}")


@pytest.fixture
def hosts():
    with netns.two_hosts() as h:
        yield h
    # two_hosts() killed anything left inside and deleted both namespaces
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10).stdout
    assert h.a.netns not in listed and h.b.netns not in listed


def _wait_in_netns(proc: netns.HostProcess, name: str, timeout: float) -> bool:
    """Poll (with a deadline) until `ip netns exec` has moved the process into `name`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.alive():
        ident = subprocess.run(["ip", "netns", "identify", str(proc.pid)], capture_output=True,
                               text=True, timeout=10).stdout.split()
        if ident == [name]:
            return True
        time.sleep(0.02)  # polling kernel state with a deadline, not synchronising on a sleep
    return False


def _run_pair(hosts, mode: str, base_env: dict, log_dir: Path, discover_timeout: float) -> dict:
    """Simulator (and, for discovery_server, the server) on A; probe client on B. Returns the
    probe's JSON plus the simulator's exit code and the veth counters' deltas."""
    env_a = netns.discovery_env(base_env, mode, hosts, "a")
    env_b = netns.discovery_env(base_env, mode, hosts, "b")
    procs: list[netns.HostProcess] = []
    before = {h: hosts.link_stats(h) for h in ("a", "b")}
    try:
        if mode == "discovery_server":
            argv, env_s = netns.discovery_server_command(hosts.a.address, base_env=env_a)
            procs.append(netns.HostProcess("discovery_server", argv, env_s, log_dir / "server.log",
                                           prefix=hosts.exec_prefix("a")).start())
        sim = netns.start_node_on(hosts, "a", "kin_sim.node",
                                  ros_args(namespace="/source", params={"arm": ARM}),
                                  env_a, log_dir, "source_sim")
        procs.append(sim)
        assert _wait_in_netns(sim, hosts.a.netns, timeout=10.0), \
            f"simulator pid {sim.pid} never entered {hosts.a.netns}:\n{sim.tail()}"
        probe = subprocess.run(
            [*hosts.exec_prefix("b"), sys.executable, "-m", "kin_bringup.netns", "probe",
             "--prefix", "/source", "--arm", ARM, "--count", str(COUNT),
             "--discover-timeout", str(discover_timeout), "--reply-timeout", "2.0"],
            env=env_b, capture_output=True, text=True, timeout=discover_timeout + 90)
        for p in procs:
            p.check()  # still alive: a dead simulator would explain a failed probe
        assert probe.returncode == 0, f"probe exit {probe.returncode}:\n{probe.stderr[-3000:]}"
        lines = [ln for ln in probe.stdout.splitlines() if ln.startswith("{")]
        assert lines, f"no JSON from probe:\n{probe.stdout[-2000:]}\n{probe.stderr[-2000:]}"
        result = json.loads(lines[-1])
    finally:
        codes = [p.stop(grace=5.0) for p in reversed(procs)]
    after = {h: hosts.link_stats(h) for h in ("a", "b")}
    result["sim_exit"] = codes[0]
    result["sim_log"] = procs[-1].tail()
    result["link"] = {h: {k: after[h][k] - before[h][k] for k in after[h]} for h in ("a", "b")}
    return result


@requires_netns
@pytest.mark.parametrize("mode", ["subnet", "static_peers", "discovery_server"])
def test_lockstep_round_trips_across_the_veth(hosts, graph_env, tmp_path, mode):
    arm = load_arm(ARM)
    r = _run_pair(hosts, mode, graph_env, tmp_path, discover_timeout=30.0)
    assert r["discovered"], f"{mode}: no discovery across the link in 30 s; sim log:\n{r['sim_log']}"
    assert not r["failed"], f"{mode}: {len(r['failed'])} commands got no reply"
    assert len(r["replies"]) == COUNT
    for rep in r["replies"]:
        q = np.array(rep["q"])
        np.testing.assert_allclose(rep["x"], arm.fk(q), atol=1e-6)
        np.testing.assert_allclose(rep["q_reached"], q, atol=1e-9)
    assert r["counters"]["timeouts"] == 0 and r["counters"]["replies_unmatched"] == 0
    # the traffic really went over the veth, both ways
    for h in ("a", "b"):
        assert r["link"][h]["tx_packets"] > COUNT and r["link"][h]["rx_packets"] > COUNT, r["link"]
    assert r["sim_exit"] == 0, r["sim_log"]  # SIGINT is a clean shutdown
    print(f"\n[two-hosts {mode}] {hosts.b.netns}({hosts.b.address}) -> {hosts.a.netns}({hosts.a.address}): "
          f"discovery {r['discovery_s']:.2f} s, {COUNT} lockstep round trips in {r['elapsed_s'] * 1e3:.1f} ms "
          f"= {r['rate_hz']:.0f} Hz (one in flight; rtt median {r['rtt_ms_median']:.2f} ms, "
          f"max {r['rtt_ms_max']:.1f} ms); veth a tx/rx packets "
          f"{r['link']['a']['tx_packets']}/{r['link']['a']['rx_packets']}")


@requires_netns
def test_localhost_range_does_not_cross_the_link(hosts, graph_env, tmp_path):
    """Negative control: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and no static peers the
    two namespaces must not discover each other (so the positive tests prove the link works,
    not some same-machine shortcut like shared memory)."""
    r = _run_pair(hosts, "localhost_only", graph_env, tmp_path, discover_timeout=5.0)
    assert not r["discovered"] and not r["replies"], r
    assert r["sim_exit"] == 0, r["sim_log"]


def test_available_reports_a_reason():
    ok, reason = netns.available()
    assert isinstance(ok, bool) and (ok or reason)


def test_setup_commands_stay_on_the_private_link():
    h = netns.TwoHosts("t")
    cmds = h.setup_commands()
    addrs = [c[c.index("add") + 1] for c in cmds if "addr" in c]
    assert addrs == ["10.200.0.1/24", "10.200.0.2/24"]
    assert h.exec_prefix("a") == ["ip", "netns", "exec", "kin-a-t"]
    assert h.peer("a").address == "10.200.0.2" and h.peer("b").address == "10.200.0.1"
    env = netns.discovery_env({"ROS_DISCOVERY_SERVER": "x"}, "static_peers", h, "b")
    assert env["ROS_STATIC_PEERS"] == "10.200.0.1" and "ROS_DISCOVERY_SERVER" not in env
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] == "UDPv4"


TRANSFER = {
    "name": "two_hosts", "target_arm": "configs/arms/three_link_target.yaml",
    "source_arm": "configs/arms/three_link_source.yaml", "samples": 300, "eval_every": 100, "runs": 1,
    "seed": 11, "parallel": 1, "grid": {"count": 25}, "babbling": {"sigma": 0.2, "sigma_delta_ratio": 1.0},
    "source": {"samples": 600}, "timeouts": {"startup_s": 60.0, "run_s": 180.0},
    "conditions": {"wnn_lpa": {"model": "wnn", "transfer": {"method": "lpa", "at": 100,
                                                            "params": {"clustering": "joint"}}}},
}


def _kin_run(cfg: dict, out: Path, env: dict, prefix: list[str] | None = None) -> dict:
    import yaml

    out.mkdir(parents=True, exist_ok=True)
    path = out / "config.in.yaml"
    path.write_text(yaml.safe_dump(cfg))
    r = subprocess.run([*(prefix or []), sys.executable, "-m", "kin_bringup.cli", "run", str(path), "--out", str(out)],
                       env=env, capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


@requires_netns
def test_transfer_experiment_across_two_hosts_equals_the_single_host_run(hosts, graph_env, tmp_path):
    """The source robot in namespace A, the target robot, transfer node, evaluator and the
    orchestrator in namespace B: the same seed gives the same results as on one host."""
    single = _kin_run(TRANSFER, tmp_path / "single", dict(graph_env))
    remote = {"prefix": hosts.exec_prefix("a"), "env": {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}}
    local = {"env": {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}}
    env_b = dict(graph_env, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    before = hosts.link_stats("a")
    split = _kin_run(dict(TRANSFER, hosts={"source": remote, "target": local}), tmp_path / "split", env_b,
                     prefix=hosts.exec_prefix("b"))
    after = hosts.link_stats("a")
    crossed = {k: after[k] - before[k] for k in after}
    a, b = single["conditions"]["wnn_lpa"], split["conditions"]["wnn_lpa"]
    assert a["samples"] == b["samples"] == [100, 200, 300]
    assert a["reaching_rate"]["per_run"] == b["reaching_rate"]["per_run"]
    assert a["mean_error_m"]["per_run"] == b["mean_error_m"]["per_run"]
    ta = json.loads((tmp_path / "single" / "transfer.json").read_text())["runs"][0]
    tb = json.loads((tmp_path / "split" / "transfer.json").read_text())["runs"][0]
    assert ta["share_within_0_01_m"] == tb["share_within_0_01_m"] and ta["pairs"] == tb["pairs"] == 100
    assert crossed["rx_bytes"] > 100_000 and crossed["tx_bytes"] > 100_000  # the replay really crossed the link
    print(f"\ntwo hosts: final reaching rate {b['reaching_rate']['per_run'][0][-1]:.3f} = single host; "
          f"transfer share within 1 cm {tb['share_within_0_01_m']:.3f} = single host; link bytes {crossed}")
