"""Two "hosts" on one machine: a pair of Linux network namespaces joined by a veth pair.

This is how Kin's multi-machine setup (docs/multi_host.md) is emulated and tested: each
namespace has its own loopback, its own interface `veth0` with a private address, and a
multicast route over that interface, so DDS discovery and data have to cross the link exactly
as they would between two machines on one subnet. Nothing else is reachable from inside: the
namespaces have no route to the outside world and no address but their own.

    with two_hosts() as hosts:
        argv = hosts.exec_prefix("a") + [sys.executable, "-m", "kin_sim.node", "--ros-args", ...]
        env = discovery_env(base_env, "subnet", hosts, "a")

The commands run (iproute2, needs CAP_SYS_ADMIN + CAP_NET_ADMIN, i.e. root outside a
restrictive sandbox) are listed by `setup_commands()`; `python -m kin_bringup.netns up|down`
runs them by hand with fixed names kin-a / kin-b.

`python -m kin_bringup.netns probe ...` is a lockstep client that sends commands to a
simulator and prints the replies and the round-trip rate as JSON (run it in the other
namespace with `ip netns exec`).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from kin_bringup.process import LIFELINE, NodeProcess

SUBNET = "10.200.0"  # private, exists only inside the two namespaces
PREFIX_LEN = 24
IFNAME = "veth0"  # same name in both namespaces: each lives in its own namespace
MULTICAST = "224.0.0.0/4"
DISCOVERY_PORT = 11811
MODES = ("subnet", "static_peers", "localhost_only", "discovery_server")
_STALE = re.compile(r"^kin-[ab]-(\d+)$")
_CMD_TIMEOUT = 15.0


class NetnsError(RuntimeError):
    pass


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    ip = shutil.which("ip")
    if ip is None:
        raise NetnsError("iproute2 `ip` not found (apt-get install -y iproute2)")
    r = subprocess.run([ip, *args], capture_output=True, text=True, timeout=_CMD_TIMEOUT)
    if check and r.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: exit {r.returncode}: {r.stderr.strip()}")
    return r


def _cap_eff() -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:"):
                return int(line.split()[1], 16)
    except (OSError, ValueError):
        pass
    return 0


CAP_NET_ADMIN, CAP_SYS_ADMIN = 12, 21
_available: tuple[bool, str] | None = None


def available() -> tuple[bool, str]:
    """(True, "") if this process may create namespaces and veth pairs, else (False, reason).

    Checks the capabilities, then really creates (and deletes) a probe namespace with a veth
    pair inside, because some sandboxes grant the capability bits but refuse the syscalls."""
    global _available
    if _available is not None:
        return _available
    if sys.platform != "linux":
        _available = (False, f"network namespaces need Linux (this is {sys.platform})")
        return _available
    if shutil.which("ip") is None:
        _available = (False, "iproute2 `ip` not found (apt-get install -y iproute2)")
        return _available
    caps = _cap_eff()
    missing = [n for n, b in (("CAP_SYS_ADMIN", CAP_SYS_ADMIN), ("CAP_NET_ADMIN", CAP_NET_ADMIN))
               if not caps >> b & 1]
    if missing:
        _available = (False, f"creating network namespaces needs {' and '.join(missing)} "
                             f"(run as root outside a restricted container; euid={os.geteuid()})")
        return _available
    probe = f"kin-probe-{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except (NetnsError, subprocess.TimeoutExpired) as e:
        _available = (False, f"`ip netns add` refused here: {e}")
        return _available
    try:
        _ip("-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1")
        _available = (True, "")
    except (NetnsError, subprocess.TimeoutExpired) as e:
        _available = (False, f"creating a veth pair refused here: {e}")
    finally:
        _ip("netns", "del", probe, check=False)
    return _available


@dataclass(frozen=True)
class Host:
    key: str  # "a" or "b"
    netns: str
    address: str  # without prefix length
    ifname: str = IFNAME

    def exec_prefix(self) -> list[str]:
        return ["ip", "netns", "exec", self.netns]


class TwoHosts:
    """Two namespaces `a` and `b` with addresses 10.200.0.1 and 10.200.0.2 on a veth pair."""

    def __init__(self, tag: str | None = None):
        tag = str(os.getpid()) if tag is None else tag
        self.hosts = {
            "a": Host("a", f"kin-a-{tag}" if tag else "kin-a", f"{SUBNET}.1"),
            "b": Host("b", f"kin-b-{tag}" if tag else "kin-b", f"{SUBNET}.2"),
        }
        self._created: list[str] = []

    def __getitem__(self, key: str) -> Host:
        if key not in self.hosts:
            raise KeyError(f"host: got {key!r}; allowed: a, b")
        return self.hosts[key]

    @property
    def a(self) -> Host:
        return self.hosts["a"]

    @property
    def b(self) -> Host:
        return self.hosts["b"]

    def exec_prefix(self, host: str) -> list[str]:
        return self[host].exec_prefix()

    def address(self, host: str) -> str:
        return self[host].address

    def peer(self, host: str) -> Host:
        return self["b" if self[host].key == "a" else "a"]

    def setup_commands(self) -> list[list[str]]:
        """The iproute2 commands that build the link (as `ip ...` argument lists)."""
        a, b = self.a, self.b
        cmds = [["netns", "add", a.netns], ["netns", "add", b.netns],
                # created directly inside a with its peer inside b: nothing appears in the
                # caller's namespace, and both ends can have the same name
                ["-n", a.netns, "link", "add", IFNAME, "type", "veth", "peer", "name", IFNAME,
                 "netns", b.netns]]
        for h in (a, b):
            cmds += [["-n", h.netns, "link", "set", "lo", "up"],
                     ["-n", h.netns, "addr", "add", f"{h.address}/{PREFIX_LEN}", "dev", h.ifname],
                     ["-n", h.netns, "link", "set", h.ifname, "up"],
                     # DDS discovery multicasts to 239.255.0.1: route it over the link
                     ["-n", h.netns, "route", "add", MULTICAST, "dev", h.ifname]]
        return cmds

    def teardown_commands(self) -> list[list[str]]:
        return [["netns", "del", h.netns] for h in (self.b, self.a)]

    def up(self) -> TwoHosts:
        try:
            for cmd in self.setup_commands():
                _ip(*cmd)
                if cmd[:2] == ["netns", "add"]:
                    self._created.append(cmd[2])
            self.wait_link(timeout=10.0)
        except BaseException:
            self.down()
            raise
        return self

    def wait_link(self, timeout: float) -> None:
        """Poll until both ends are operationally up with their address (no longer tentative)."""
        deadline = time.monotonic() + timeout
        while True:
            ok = all("state UP" in _ip("-n", h.netns, "link", "show", h.ifname).stdout
                     and h.address in _ip("-n", h.netns, "-4", "addr", "show", h.ifname).stdout
                     for h in (self.a, self.b))
            if ok:
                return
            if time.monotonic() > deadline:
                raise NetnsError(f"veth link not up within {timeout}s")
            time.sleep(0.05)  # polling kernel state with a deadline

    def pids(self, host: str) -> list[int]:
        r = _ip("netns", "pids", self[host].netns, check=False)
        return [int(p) for p in r.stdout.split() if p.isdigit()]

    def down(self, grace: float = 3.0) -> None:
        """Kill whatever still runs inside our namespaces (TERM, then KILL), delete them."""
        for ns in list(reversed(self._created)):
            host = next(h for h in self.hosts.values() if h.netns == ns)
            for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, 5.0)):
                pids = self.pids(host.key)
                if not pids:
                    break
                for pid in pids:
                    try:
                        os.kill(pid, sig)
                    except ProcessLookupError:
                        pass
                deadline = time.monotonic() + wait
                while self.pids(host.key) and time.monotonic() < deadline:
                    time.sleep(0.05)  # polling for exit with a deadline
            _ip("netns", "del", ns, check=False)
            self._created.remove(ns)

    def link_stats(self, host: str) -> dict[str, int]:
        """rx/tx byte and packet counters of the host's veth end (proof traffic crossed it)."""
        base = Path("/sys/class/net") / IFNAME / "statistics"
        r = subprocess.run([*self.exec_prefix(host), "cat", *(str(base / f) for f in
                            ("rx_bytes", "tx_bytes", "rx_packets", "tx_packets"))],
                           capture_output=True, text=True, timeout=_CMD_TIMEOUT, check=True)
        vals = [int(v) for v in r.stdout.split()]
        return dict(zip(("rx_bytes", "tx_bytes", "rx_packets", "tx_packets"), vals, strict=True))


def cleanup_stale() -> list[str]:
    """Delete kin-a-<pid>/kin-b-<pid> namespaces left by runs whose process no longer exists.

    Not called automatically: a run in another PID namespace (container) sharing this network
    stack would look dead from here. Run it by hand (`python -m kin_bringup.netns cleanup`)."""
    removed = []
    r = _ip("netns", "list", check=False)
    for line in r.stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        m = _STALE.match(name)
        if not m:
            continue
        pid = int(m.group(1))
        try:
            os.kill(pid, 0)
            continue  # owner alive
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        _ip("netns", "del", name, check=False)
        removed.append(name)
    return removed


@contextmanager
def two_hosts(tag: str | None = None) -> Iterator[TwoHosts]:
    """Create the two namespaces + veth (names unique per process), delete them afterwards."""
    ok, reason = available()
    if not ok:
        raise NetnsError(reason)
    hosts = TwoHosts(tag).up()
    try:
        yield hosts
    finally:
        hosts.down()


# ---------------------------------------------------------------------------------------------
# Discovery configuration across the link

def discovery_env(base: dict[str, str], mode: str, hosts: TwoHosts, host: str,
                  domain_id: int | None = None) -> dict[str, str]:
    """Environment for a node on `host` so it discovers nodes on the other host.

    subnet:           multicast discovery over the link (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET)
    static_peers:     LOCALHOST range + ROS_STATIC_PEERS=<other host> (unicast, no multicast needed)
    localhost_only:   LOCALHOST and no peers: must NOT cross (negative control)
    discovery_server: ROS_DISCOVERY_SERVER=<host a>:11811, a server runs on host a
    """
    if mode not in MODES:
        raise ValueError(f"mode: got {mode!r}; allowed: {', '.join(MODES)}")
    env = dict(base)
    for k in ("ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER", "ROS_LOCALHOST_ONLY",
              "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "ROS_SUPER_CLIENT"):
        env.pop(k, None)
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"  # SHM would bypass the link on one machine
    env["RMW_IMPLEMENTATION"] = env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    if mode == "subnet":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    elif mode == "static_peers":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env["ROS_STATIC_PEERS"] = hosts.peer(host).address
    elif mode == "localhost_only":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    else:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        env["ROS_DISCOVERY_SERVER"] = f"{hosts.a.address}:{DISCOVERY_PORT}"
    return env


def discovery_server_command(address: str, port: int = DISCOVERY_PORT,
                             base_env: dict[str, str] | None = None) -> tuple[list[str], dict[str, str]]:
    """argv + env for eProsima's fast-discovery-server shipped in the venv's bin/.

    The PyPI wheels ship the binary but not its library path: `fastdds discovery` fails with
    "libfastrtps.so.2.14: cannot open shared object file"; LD_LIBRARY_PATH fixes it."""
    bindir = Path(sys.prefix) / "bin"
    exe = sorted(bindir.glob("fast-discovery-server-*"))
    if not exe:
        raise NetnsError(f"fast-discovery-server not found in {bindir}")
    libdirs = [str(Path(sys.prefix) / "lib")]
    for sp in {p for p in sys.path if p.endswith("site-packages")}:
        libdirs += sorted(glob.glob(os.path.join(sp, "ros_fastrtps.libs")))
    env = dict(os.environ if base_env is None else base_env)
    env["LD_LIBRARY_PATH"] = os.pathsep.join(libdirs + [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p])
    return [str(exe[-1]), "-i", "0", "-l", address, "-p", str(port)], env


# ---------------------------------------------------------------------------------------------
# Processes on a host

class HostProcess(NodeProcess):
    """NodeProcess whose command runs behind a prefix (e.g. `ip netns exec kin-a-123`).

    `ip netns exec` execs the command, so the pid and process group are the node's own and
    NodeProcess.stop's SIGINT -> SIGTERM -> SIGKILL escalation reaches it unchanged. Its stdin
    is NodeProcess's lifeline pipe: a command run through kin_common.lifeline (as
    start_node_on does) dies with this process."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log_path: Path,
                 prefix: list[str] | None = None):
        super().__init__(name, module="", args=[], env=env, log_path=log_path)
        self.argv, self.prefix = list(argv), list(prefix or [])

    def command(self) -> list[str]:
        return [*self.prefix, *self.argv]


def start_node_on(hosts: TwoHosts, host: str, module: str, ros_args: list[str],
                  env: dict[str, str], log_dir: Path, name: str) -> HostProcess:
    """`python -m <module> <ros_args>` inside the host's namespace (like process.start_node)."""
    return HostProcess(name, [sys.executable, "-m", LIFELINE, module, *ros_args], env,
                       Path(log_dir) / f"{name}.log", prefix=hosts.exec_prefix(host)).start()


# ---------------------------------------------------------------------------------------------
# Probe client: lockstep round trips to a simulator, results as JSON on stdout

def probe(prefix: str, arm_path: str, count: int, discover_timeout: float,
          reply_timeout: float, seed: int = 0) -> dict:
    import numpy as np
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from kin_common.lockstep import LockstepClient
    from kin_sim.arm import load_arm

    arm = load_arm(arm_path)
    ctx = Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    node = Node("netns_probe", context=ctx)
    ex.add_node(node)
    out: dict = {"prefix": prefix, "count": count, "discovered": False, "replies": [],
                 "failed": [], "discovery_s": None, "elapsed_s": None, "rate_hz": None}

    def spin_until(pred, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline:
                return False
            ex.spin_once(timeout_sec=0.01)
        return True

    try:
        done: dict[int, tuple] = {}
        failed: list[int] = []
        lock = LockstepClient(node, arm.dof, arm.joint_names, prefix=prefix,
                              on_done=lambda tag, q, qr, x: done.__setitem__(tag, (q, qr, x)),
                              on_failed=lambda tag, q: failed.append(tag),
                              timeout_s=reply_timeout, retries=2)
        t0 = time.monotonic()
        p = prefix.rstrip("/")

        def matched() -> bool:
            # command subscription matched, and the reply topics' publishers discovered (else
            # the first round trip also pays for the rest of endpoint discovery)
            return lock.ready() and all(node.count_publishers(f"{p}/{t}") > 0
                                        for t in ("joint_states", "end_effector"))

        out["discovered"] = spin_until(matched, discover_timeout)
        out["discovery_s"] = time.monotonic() - t0
        if not out["discovered"]:
            return out
        qs = arm.sample_q(np.random.default_rng(seed), count)
        t1 = time.monotonic()
        # strictly one command in flight: the rate is round trips, not pipelined throughput
        for q in qs:
            ts = time.monotonic()
            tag = lock.send(q)
            spin_until(lambda tag=tag: tag in done or tag in failed, reply_timeout * 4)
            if tag in done:
                qc, qr, x = done[tag]
                out["replies"].append({"q": [float(v) for v in qc], "q_reached": [float(v) for v in qr],
                                       "x": [float(v) for v in x],
                                       "rtt_ms": (time.monotonic() - ts) * 1e3})
            else:
                out["failed"].append([float(v) for v in q])
        out["elapsed_s"] = time.monotonic() - t1
        if out["replies"]:
            rtts = sorted(r["rtt_ms"] for r in out["replies"])
            out["rate_hz"] = len(out["replies"]) / out["elapsed_s"]
            out["rtt_ms_median"] = rtts[len(rtts) // 2]
            out["rtt_ms_max"] = rtts[-1]
        out["counters"] = lock.counters.as_dict()
        return out
    finally:
        ex.remove_node(node)
        node.destroy_node()
        ex.shutdown()
        if ctx.ok():
            ctx.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m kin_bringup.netns", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("cleanup", help="delete kin-a-<pid>/kin-b-<pid> left by dead runs")
    for c in ("up", "down", "commands"):
        s = sub.add_parser(c, help=f"{c} the namespaces kin-a / kin-b (or kin-a-TAG / kin-b-TAG)")
        s.add_argument("--tag", default="", help="name suffix (default: none -> kin-a, kin-b)")
    p = sub.add_parser("probe", help="lockstep round trips to a simulator; JSON on stdout")
    p.add_argument("--prefix", default="/source")
    p.add_argument("--arm", required=True)
    p.add_argument("--count", type=int, default=20)
    p.add_argument("--discover-timeout", type=float, default=30.0)
    p.add_argument("--reply-timeout", type=float, default=2.0)
    p.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    if a.cmd == "probe":
        print(json.dumps(probe(a.prefix, a.arm, a.count, a.discover_timeout, a.reply_timeout, a.seed)),
              flush=True)
        return 0
    if a.cmd == "cleanup":
        for name in cleanup_stale():
            print(f"deleted {name}")
        return 0
    hosts = TwoHosts(a.tag)
    if a.cmd == "commands":
        for cmd in hosts.setup_commands():
            print("ip " + " ".join(cmd))
        return 0
    if a.cmd == "up":
        ok, reason = available()
        if not ok:
            print(f"error: {reason}", file=sys.stderr)
            return 2
        hosts.up()
        for h in hosts.hosts.values():
            print(f"{h.netns}: {h.address}/{PREFIX_LEN} on {h.ifname}")
        return 0
    hosts._created = [h.netns for h in (hosts.a, hosts.b)
                      if h.netns in _ip("netns", "list", check=False).stdout.split()]
    hosts.down()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
