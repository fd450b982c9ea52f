"""The orchestrator: runs an experiment through the node graph, condition by condition and seed
by seed, each run on a private ROS domain with every node in its own OS process.

Phases of a run (the way a launch file plus a test script would drive them):
  1. (transfer conditions) the source robot, pre-trained once per seed in its own phase,
     is brought up from its saved sample store and publishes its latched database;
  2. the target simulator, learner and evaluator (and the transfer node) start;
  3. once the graph is up, the target learner is started (std_srvs/Trigger ~/start); it pauses
     at every checkpoint for the evaluator and at T_guided for the transfer;
  4. evaluations are collected from <target>/evaluation until the last sample count;
  5. every process is stopped (SIGINT, SIGTERM, SIGKILL) whatever happened.
A node that dies fails the run with the node's name and its last log lines.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import UInt64
from std_srvs.srv import Trigger

from kin_bringup import resume
from kin_bringup.experiment import Condition, Experiment, available_cores
from kin_bringup.forkserver import ForkServer
from kin_bringup.process import NodeDied, NodeProcess, start_node, stop_all
from kin_common import dds, qos
from kin_common.domains import private_domain
from kin_common.errors import ConfigError, KinError
from kin_common.files import write_atomic
from kin_common.runner import shut_down
from kin_eval.grid import save_grid, test_grid
from kin_eval.metrics import Evaluation
from kin_eval.node import evaluation_from_status
from kin_eval.results import RunCurve

SOURCE_NS, TARGET_NS = "/source", "/target"
# A run's own node tears down in milliseconds; longer means a DDS deadlock (_Graph.close).
# KIN_CLOSE_TIMEOUT_S overrides it (tests).
CLOSE_TIMEOUT_S = float(os.environ.get("KIN_CLOSE_TIMEOUT_S", "30"))


class RunFailed(RuntimeError):
    pass


class Cancelled(RuntimeError):
    pass


@dataclass
class RunSpec:
    condition: Condition
    run: int
    seed: int

    @property
    def tag(self) -> str:
        return f"{self.condition.name}_run{self.run:02d}"


@dataclass
class RunResult:
    spec: RunSpec
    curve: RunCurve
    wall_time_s: float
    store: Path
    transfer_report: Path | None = None
    error: str | None = None
    restarts: list[str] = field(default_factory=list)
    # Wall seconds of each phase of the run, in order (RunPhases): where a run's time goes.
    phases: dict[str, float] = field(default_factory=dict)


Progress = Callable[[RunSpec, int, float | None], None]  # spec, samples, reaching rate


class RunPhases(dict):
    """Wall seconds per phase of a run: mark(name) closes the phase that ran since the last mark."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        super().__init__()
        self._clock = clock
        self._t = clock()

    def mark(self, name: str) -> None:
        now = self._clock()
        self[name] = self.get(name, 0.0) + now - self._t
        self._t = now


def node_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    return dds.with_defaults(env)


def write_params(path: Path, params: dict) -> Path:
    """A ROS 2 parameter file for one node ('/**' matches the node wherever it is remapped)."""
    nested: dict = {}
    for key, value in params.items():
        d = nested
        *head, last = key.split(".")
        for h in head:
            d = d.setdefault(h, {})
        d[last] = value
    path.parent.mkdir(parents=True, exist_ok=True)
    # atomic like every file Kin writes for others to read (a rerun rewrites it in place)
    return write_atomic(path, yaml.safe_dump({"/**": {"ros__parameters": nested}}, sort_keys=False))


class _Graph:
    """This process's own node on the run's domain: starts the learner, collects evaluations."""

    def __init__(self, domain_id: int, name: str):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.evaluations: list[Evaluation] = []
        self.checkpoints: dict[str, int] = {}
        self._clients: dict[str, object] = {}

    def client(self, service: str):
        """The Trigger client of `service`, made once. Made before the nodes start, it is
        discovered with them: made only when first called, its discovery came after the graph's
        and cost each run ~0.3 s."""
        if service not in self._clients:
            self._clients[service] = self.node.create_client(Trigger, service)
        return self._clients[service]

    def watch_evaluations(self, ns: str) -> None:
        self.node.create_subscription(DiagnosticStatus, f"{ns}/evaluation",
                                      lambda m: self.evaluations.append(evaluation_from_status(m)), qos.RESULTS)

    def watch_checkpoint(self, ns: str) -> None:
        self.node.create_subscription(UInt64, f"{ns}/checkpoint",
                                      lambda m: self.checkpoints.__setitem__(ns, int(m.data)), qos.LATCHED)

    def node_endpoints(self, name: str, ns: str) -> set[bytes]:
        """The endpoint ids of node `ns`/`name`'s /rosout publisher (every Kin node has one, rclpy's
        default): a restarted node's differ from its dead predecessor's, which the graph still
        lists until its lease expires."""
        return {bytes(i.endpoint_gid) for i in self.node.get_publishers_info_by_topic("/rosout")
                if (i.node_name, i.node_namespace) == (name, ns)}

    def spin_until(self, pred: Callable[[], bool], timeout: float, procs: list[NodeProcess],
                   cancel: threading.Event, what: str, tick: Callable[[], None] | None = None,
                   on_death: Callable[[object, NodeDied], bool] | None = None) -> None:
        """Spin until pred(); a node that died raises NodeDied unless on_death handled it."""
        deadline = time.monotonic() + timeout
        last_check = 0.0
        while not pred():
            now = time.monotonic()
            if cancel.is_set():
                raise Cancelled("interrupted")
            if now > deadline:
                raise RunFailed(f"timed out after {timeout:.0f} s waiting for {what}")
            if now - last_check > 0.25:
                for p in list(procs):
                    try:
                        p.check()  # raises NodeDied with the node's last log lines
                    except NodeDied as e:
                        if on_death is None or not on_death(p, e):
                            raise
                if tick is not None:
                    tick()
                last_check = now
            self.executor.spin_once(timeout_sec=0.02)

    def call_trigger(self, service: str, procs, cancel, timeout: float, attempt_s: float = 3.0,
                     tick: Callable[[], None] | None = None,
                     on_death: Callable[[object, NodeDied], bool] | None = None) -> str:
        """Call an idempotent Trigger service, asking again when no response comes: right after
        discovery the server's response writer may not be matched to our reader yet, and
        rmw_fastrtps then drops the response ("failed to send response (timeout)")."""
        client = self.client(service)
        self.spin_until(client.service_is_ready, timeout, procs, cancel, f"service {service}")
        deadline = time.monotonic() + timeout
        while True:
            fut = client.call_async(Trigger.Request())
            try:
                self.spin_until(fut.done, min(attempt_s, max(0.0, deadline - time.monotonic())), procs, cancel,
                                f"a reply from {service}", tick, on_death)
                break
            except RunFailed:
                client.remove_pending_request(fut)
                if time.monotonic() >= deadline:
                    raise RunFailed(f"timed out after {timeout:.0f} s waiting for a reply from {service}") from None
        res = fut.result()
        if not res.success:
            raise RunFailed(f"{service}: {res.message}")
        return res.message

    def close(self, timeout: float) -> bool:
        """Destroy the node and shut the context down; False if that did not end within
        `timeout` s. Fast DDS 2.14 can deadlock while it deletes a writer, when a remote
        participant's liveliness check fires at the same moment (eProsima/Fast-DDS#6502,
        #6193; seen once in a sweep of ~1000 runs, after the run had finished). The teardown
        then never returns, and the process's other participants may stop receiving. So it
        runs in a daemon thread that is abandoned if it hangs; the caller must then end the
        process (Orchestrator.dds_hung)."""
        def teardown():
            self.executor.shutdown()
            self.node.destroy_node()
            if self.context.ok():
                self.context.try_shutdown()
        t = threading.Thread(target=teardown, name="dds-teardown", daemon=True)
        t.start()
        t.join(timeout)
        return not t.is_alive()


class _InProcessNode:
    """A node of an InProcessGroup, with the NodeProcess methods the orchestrator uses."""

    def __init__(self, group: InProcessGroup, name: str):
        self.group, self.name = group, name

    def check(self) -> None:
        if self.group.error is not None:
            raise NodeDied(self.name, None, self.group.error)

    def tail(self, lines: int = 15) -> str:
        return self.group.error or ""


class InProcessGroup:
    """The nodes of one run in this process: one Context, one executor spinning in a thread.
    Same phases and parameters as the process launcher; for tests and debugging."""

    def __init__(self, domain_id: int):
        from kin_eval.node import EvaluatorNode
        from kin_learner.node import LearnerNode
        from kin_sim.node import SimulatorNode
        from kin_transfer.node import TransferNode

        self.classes = {"sim": SimulatorNode, "learner": LearnerNode, "transfer": TransferNode, "evaluator": EvaluatorNode}
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: list[Node] = []
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        import traceback
        try:
            while not self._stop.is_set() and self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception as e:  # a node callback raised: the run fails with it
            self.error = "".join(traceback.format_exception(e)).strip()

    def start(self, kind: str, ns: str, name: str, params: dict) -> _InProcessNode:
        from rclpy.parameter import Parameter

        node = self.classes[kind](context=self.context, namespace=ns,
                                  parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        self.nodes.append(node)
        self.executor.add_node(node)
        return _InProcessNode(self, name)

    def shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        shut_down(self.context, self.executor, self.nodes)


class _Launcher:
    """Starts a run's nodes as OS processes (the default) or in this process (in_process)."""

    def __init__(self, orch: Orchestrator, claim):
        self.orch, self.claim, self.env = orch, claim, node_env(claim.domain_id)
        self.group = InProcessGroup(claim.domain_id) if orch.in_process else None
        self.handles: list = []
        self.specs: dict[int, tuple[str, str, str, dict]] = {}  # id(handle) -> how it was started
        self.restarts: list[str] = []

    def find(self, kind: str, ns: str):
        for h in self.handles:
            k, n, _, _ = self.specs[id(h)]
            if (k, n) == (kind, ns):
                return h
        return None

    def restart(self, handle, **param_changes):
        """Start a dead node again with its parameters (a learner reloads its store)."""
        kind, ns, tag, params = self.specs.pop(id(handle))
        self.handles.remove(handle)
        if isinstance(handle, NodeProcess):
            handle.stop(grace=0.5)  # reaps it
        self.restarts.append(f"{ns.rstrip('/')}/{kind}")
        return self.start(kind, ns, tag, dict(params, **param_changes))

    def start(self, kind: str, ns: str, tag: str, params: dict):
        name = f"{tag}{ns.replace('/', '_')}_{kind}"
        pfile = write_params(self.orch.out / "params" / f"{name}.yaml", params)
        if self.group is not None:
            h = self.group.start(kind, ns, name, params)
        else:
            # The source robot's nodes run on the source host; the rest beside the target.
            host = self.orch.exp.hosts.get("source" if ns == SOURCE_NS else "target", {})
            h = start_node(kind, env=dict(self.env, **host.get("env", {})), log_dir=self.orch.logs, name=name,
                           namespace=ns, params_file=pfile, keep_fds=(self.claim.fd, *self.orch.keep_fds),
                           prefix=host.get("prefix"), server=self.orch.fork_server)
        self.handles.append(h)
        self.specs[id(h)] = (kind, ns, tag, params)
        if getattr(h, "forked", False):
            with self.orch._count_lock:  # runs start nodes from several threads
                self.orch.forked_nodes += 1
        return h

    def stop(self) -> None:
        stop_all([h for h in self.handles if isinstance(h, NodeProcess)])
        if self.group is not None:
            self.group.shutdown()


def _where_it_stood(graph: _Graph, nodes: _Launcher) -> str:
    """What a run the orchestrator gave up on (a timeout, a refused call) had done, for its
    error: the last evaluation and learner pause seen, the restarts, and the last log lines of
    the run's target learner and evaluator."""
    last = graph.evaluations[-1].samples if graph.evaluations else None
    parts = [f"last evaluation at {last} samples" if last is not None else "no evaluation yet",
             f"learner paused last at {graph.checkpoints[TARGET_NS]} samples" if TARGET_NS in graph.checkpoints
             else "no learner pause seen",
             f"restarted: {', '.join(nodes.restarts)}" if nodes.restarts else "no restarts"]
    for kind in ("learner", "evaluator"):
        h = nodes.find(kind, TARGET_NS)
        if isinstance(h, NodeProcess):
            tail = h.tail(6).strip()
            parts.append(f"{kind} log: " + (" | ".join(tail.splitlines()) if tail else "(empty)"))
    return "; ".join(parts)


class Orchestrator:
    def __init__(self, exp: Experiment, out: Path, progress: Progress | None = None,
                 log: Callable[[str], None] = print, in_process: bool = False, keep_fds: tuple[int, ...] = ()):
        self.exp, self.out, self.progress, self.log = exp, Path(out), progress, log
        self.keep_fds = tuple(keep_fds)  # inherited by every node (the results folder's claim)
        self.in_process = in_process
        if in_process and (exp.faults or exp.on_node_death == "restart" or exp.hosts):
            raise ConfigError("faults/on_node_death/hosts", "in-process run",
                              "process runs only (in-process nodes cannot be killed, restarted or moved)")
        self.cancel = threading.Event()
        # Set when a run's DDS teardown hung (_Graph.close): the sweep stops at once, as if
        # cancelled, and the process must end without waiting for that thread (kin_bringup.run).
        self.dds_hung: list[str] = []
        # Node processes are forked from a pre-imported server while run() runs (kin_bringup.
        # forkserver); KIN_FORK_SERVER=0 starts every node as a new interpreter instead.
        self.use_fork_server = not in_process and os.environ.get("KIN_FORK_SERVER", "1") != "0"
        self.fork_server: ForkServer | None = None
        self.forked_nodes = 0  # node processes started as forks of it (the others: new interpreters)
        self._count_lock = threading.Lock()
        self.fingerprint = resume.fingerprint(exp.resolved())
        self._prefetch_setting = prefetch_setting()  # a bad KIN_PREFETCH fails before any run
        self.prefetch = learner_prefetch(exp.parallel, self._prefetch_setting)  # _run sets it per phase
        self.grid_file = self.out / "grid.csv"
        self.logs = self.out / "logs"

    # -- layout ------------------------------------------------------------------------------
    def specs(self) -> list[RunSpec]:
        # Seeds: run k of every condition shares seed base + k, so conditions differ only in
        # what they compare (paired design), and the source store of that seed is shared.
        return [RunSpec(c, k, self.exp.seed + k) for k in range(self.exp.runs) for c in self.exp.conditions.values()]

    def source_store(self, seed: int) -> Path:
        if self.exp.source.get("store"):
            return Path(self.exp.source["store"])
        return self.out / "source" / f"seed{seed}.db"

    def prepare(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        save_grid(self.grid_file, test_grid(self.exp.target_arm, self.exp.grid["count"]), self.exp.target_arm.name)
        for sub in ("samples", "transfer", "source"):
            (self.out / sub).mkdir(exist_ok=True)

    # -- node parameters ----------------------------------------------------------------------
    def _sim_params(self, arm_path: Path, seed: int) -> dict:
        s = self.exp.sim
        return {"arm": str(arm_path), "mode": s["mode"], "noise_std": s["noise_std"], "max_steps": s["max_steps"], "seed": seed}

    def _learner_params(self, arm_path: Path, model: str, params: dict, samples: int, seed: int, store: Path,
                        run_id: str, eval_every: int, transfer_at: int, babbling: dict | None = None) -> dict:
        b, t = babbling or self.exp.babbling, self.exp.timeouts
        out = {"arm": str(arm_path), "model": model, "samples": samples, "seed": seed, "store": str(store),
               "run_id": run_id, "eval_every": eval_every, "transfer_at": transfer_at,
               "prefetch": self.prefetch,
               "transfer_timeout_s": t["transfer_s"], "reply_timeout_s": t["reply_s"],
               # every babbling key of the config is the learner parameter babbling.<key>
               **{f"babbling.{k}": v for k, v in b.items()}}
        for k, v in params.items():
            out[f"{model}.{k}"] = 0 if v is None else v
        return out

    # -- phases ---------------------------------------------------------------------------------
    def pretrain_source(self, seed: int) -> Path:
        """Babble the source robot to its sample budget once per seed (kept across conditions)."""
        store = self.source_store(seed)
        want = self.exp.source["samples"]
        if store.exists() and _own_count(store, f"source_seed{seed}", "source") >= want:
            return store
        if self.exp.source.get("store"):
            raise RunFailed(f"source.store {store} holds fewer than {want} own samples")
        for suffix in ("", "-wal", "-shm"):  # a partial pre-training (interrupted) starts afresh:
            Path(f"{store}{suffix}").unlink(missing_ok=True)  # a resumed one would explore differently
        tag = f"source_seed{seed}"
        with private_domain(start=seed % 90 + 1) as claim:
            graph = _Graph(claim.domain_id, f"orchestrator_{tag}")
            nodes = _Launcher(self, claim)
            try:
                graph.watch_checkpoint(SOURCE_NS)
                nodes.start("sim", SOURCE_NS, tag, self._sim_params(self.exp.source_arm_path, seed))
                lp = self._learner_params(self.exp.source_arm_path, self.exp.source["model"], self.exp.source["params"] or {},
                                          want, seed + 1_000_003, store, tag, 0, 0)
                lp["autostart"] = True
                nodes.start("learner", SOURCE_NS, tag, lp)
                graph.spin_until(lambda: graph.checkpoints.get(SOURCE_NS, -1) >= want, self.exp.timeouts["run_s"],
                                 nodes.handles, self.cancel, f"the source to collect {want} samples")
            finally:
                nodes.stop()
                self._close(graph, tag)
        return store

    def run_one(self, spec: RunSpec) -> RunResult:
        exp, cond, t0 = self.exp, spec.condition, time.monotonic()
        store = self.out / "samples" / f"{spec.tag}.db"
        for suffix in ("", "-wal", "-shm"):  # a rerun into the same folder starts afresh
            Path(f"{store}{suffix}").unlink(missing_ok=True)
        report = self.out / "transfer" / f"{spec.tag}.json" if cond.uses_transfer else None
        curve = RunCurve(condition=cond.name, run=spec.run, seed=spec.seed)
        phases = RunPhases()
        with private_domain(start=(spec.seed * 7 + spec.run) % 90 + 1) as claim:
            graph = _Graph(claim.domain_id, f"orchestrator_{spec.tag}")
            nodes = _Launcher(self, claim)
            procs = nodes.handles
            phases.mark("own node")
            try:
                graph.watch_evaluations(TARGET_NS)
                graph.client(f"{TARGET_NS}/learner/start")
                if cond.uses_transfer:
                    src_store = self.source_store(spec.seed)
                    tag = spec.tag
                    nodes.start("sim", SOURCE_NS, tag, self._sim_params(exp.source_arm_path, spec.seed))
                    sp = self._learner_params(exp.source_arm_path, exp.source["model"], exp.source["params"] or {},
                                              exp.source["samples"], spec.seed + 1_000_003, src_store,
                                              f"source_seed{spec.seed}", 0, 0)
                    nodes.start("learner", SOURCE_NS, tag, sp)
                nodes.start("sim", TARGET_NS, spec.tag, self._sim_params(exp.target_arm_path, spec.seed))
                transfer = cond.transfer or {}
                lp = self._learner_params(exp.target_arm_path, cond.model, cond.params, exp.samples, spec.seed, store,
                                          spec.tag, exp.eval_every, transfer.get("at", 0), exp.babbling_of(cond.name))
                lp.update(_trust_params(transfer.get("trust")))
                for k, v in (cond.answer_params or {}).items():  # the model of the answers to the evaluator
                    lp[f"answer.{k}"] = 0 if v is None else v
                nodes.start("learner", TARGET_NS, spec.tag, lp)
                nodes.start("evaluator", TARGET_NS, spec.tag, {
                    "arm": str(exp.target_arm_path), "grid_file": str(self.grid_file),
                    "threshold_m": exp.threshold_m, "model_label": cond.model})
                if cond.uses_transfer:
                    nodes.start("transfer", "/", spec.tag, self._transfer_params(spec, report))
                phases.mark("start nodes")
                startup = exp.timeouts["startup_s"]
                # The graph is up when the evaluator listens to the learner's checkpoints and the
                # learner listens to the simulator (and, with transfer, the transfer node is there).
                n = graph.node
                graph.spin_until(lambda: n.count_subscribers(f"{TARGET_NS}/checkpoint") >= 1
                                 and n.count_subscribers(f"{TARGET_NS}/joint_command") >= 1
                                 and (not cond.uses_transfer or n.count_publishers(f"{TARGET_NS}/transferred_samples") >= 1),
                                 startup, procs, self.cancel, "the node graph to come up")
                phases.mark("graph up")

                pending_faults = list(exp.faults)
                # Restarted nodes not yet seen in the graph: (handle, kind, namespace, endpoints of
                # the dead one, deadline). One that never comes up (a process wedged before its node
                # exists) is killed at its deadline, which counts as another death: restarted again
                # or the run fails. The dead node stays in the graph until its lease runs out, so
                # the new one is told apart by its own endpoints.
                coming_up: list[tuple[object, str, str, set[bytes], float]] = []
                wedged: set[int] = set()  # id() of the handles killed that way

                def watch_restarted() -> None:
                    for item in list(coming_up):
                        h, kind, ns, old, deadline = item
                        if graph.node_endpoints(kind, ns) - old:
                            coming_up.remove(item)
                        elif time.monotonic() > deadline and isinstance(h, NodeProcess):
                            coming_up.remove(item)
                            self.log(f"  {spec.tag}: restarted {ns}/{kind} not in the graph within "
                                     f"{startup:.0f} s; killing it")
                            wedged.add(id(h))
                            h.kill()

                def tick():
                    watch_restarted()
                    if not graph.evaluations:
                        return
                    last = graph.evaluations[-1]
                    if self.progress:
                        self.progress(spec, last.samples, last.reaching_rate)
                    for f in list(pending_faults):  # fault injection: SIGKILL a node mid-run
                        ns = TARGET_NS if f["robot"] == "target" else SOURCE_NS
                        h = nodes.find(f["kill"], ns if f["kill"] != "transfer" else "/")
                        if last.samples >= f["at_samples"] and isinstance(h, NodeProcess):
                            pending_faults.remove(f)
                            self.log(f"  {spec.tag}: fault injection: SIGKILL {ns}/{f['kill']} at {last.samples} samples")
                            h.kill()

                def on_death(handle, err: NodeDied) -> bool:
                    coming_up[:] = [c for c in coming_up if c[0] is not handle]  # it came up or died
                    if exp.on_node_death != "restart" or len(nodes.restarts) >= exp.max_restarts:
                        if id(handle) in wedged:  # say why it was killed, not only that it was
                            raise RunFailed(f"{err.name} was restarted but did not come up within "
                                            f"{startup:.0f} s; killed, and no restarts left")
                        return False
                    kind, ns = nodes.specs[id(handle)][:2]
                    self.log(f"  {spec.tag}: {err.name} died (code {err.returncode}); restarting it")
                    old = graph.node_endpoints(kind, ns)
                    # A restarted learner was already started once: it goes on by itself.
                    new = nodes.restart(handle, **({"autostart": True} if kind == "learner" else {}))
                    coming_up.append((new, kind, ns, old, time.monotonic() + startup))
                    return True

                # Faults and deaths are watched while the start call waits too: a lost reply
                # can cost a retry of seconds, and the learner runs meanwhile.
                # The learner's CPU from here (it idles until started) to the last evaluation.
                learner = nodes.find("learner", TARGET_NS)
                cpu_at_start = learner.cpu_seconds() if isinstance(learner, NodeProcess) else None
                graph.call_trigger(f"{TARGET_NS}/learner/start", procs, self.cancel, startup,
                                   tick=tick, on_death=on_death)
                phases.mark("start call")
                graph.watch_checkpoint(TARGET_NS)
                learner_done_at: list[float] = []  # when the learner was first seen at the end

                def finished() -> bool:
                    if any(e.samples >= exp.samples for e in graph.evaluations):
                        return True
                    # The learner has reached the end; the last evaluation must follow soon.
                    if graph.checkpoints.get(TARGET_NS, -1) >= exp.samples:
                        if not learner_done_at:
                            learner_done_at.append(time.monotonic())
                        if time.monotonic() - learner_done_at[0] > exp.timeouts["startup_s"]:
                            raise RunFailed(f"the learner reached {exp.samples} samples but no evaluation at "
                                            f"{exp.samples} came within {exp.timeouts['startup_s']:.0f} s")
                    return False

                graph.spin_until(finished, exp.timeouts["run_s"], procs, self.cancel,
                                 f"the evaluation at {exp.samples} samples", tick, on_death)
                phases.mark("learning")
                tick()
                # Learner CPU of the run (issue targets): only when the same process ran it all.
                if cpu_at_start is not None and f"{TARGET_NS}/learner" not in nodes.restarts:
                    cpu_at_end = learner.cpu_seconds()
                    curve.learner_cpu_s = None if cpu_at_end is None else cpu_at_end - cpu_at_start
            except (NodeDied, RunFailed, KinError) as e:
                phases.mark("failed")  # from the last phase that ended to the failure
                error = f"{e}; {_where_it_stood(graph, nodes)}" if isinstance(e, RunFailed) else str(e)
            else:
                error = None
            finally:
                nodes.stop()
                phases.mark("stop nodes")
                self._close(graph, spec.tag)
                phases.mark("own node")
        curve.evaluations = _by_count(graph.evaluations)
        result = RunResult(spec, curve, time.monotonic() - t0, store, report, error=error,
                           restarts=list(nodes.restarts), phases=phases)
        if error is None:
            self._record(result)
        return result

    def _close(self, graph: _Graph, tag: str) -> None:
        """Tear down a run's own node, within CLOSE_TIMEOUT_S. If it hangs (a DDS deadlock,
        _Graph.close), no further run starts here and the running ones are cancelled: this
        process's DDS may be wedged. The run itself has ended (its nodes are stopped), so its
        result still counts."""
        if not graph.close(CLOSE_TIMEOUT_S):
            self.dds_hung.append(tag)
            self.log(f"  {tag}: the DDS teardown of this process's node hung for {CLOSE_TIMEOUT_S:.0f} s "
                     "(a Fast DDS deadlock); stopping the sweep")
            self.cancel.set()

    def _record(self, res: RunResult) -> None:
        """runs/<tag>.json, the run's proof of being finished (kin_bringup.resume), written last:
        a run killed before this point is run again by `kin run --resume`."""
        spec = res.spec
        own = resume.seal_store(res.store, spec.tag) if res.store.exists() else 0
        if own < self.exp.samples:
            return
        files = [res.store] + ([res.transfer_report] if res.transfer_report is not None and res.transfer_report.exists() else [])
        resume.write_record(self.out, tag=spec.tag, condition=spec.condition.name, run=spec.run, seed=spec.seed,
                            config_fingerprint=self.fingerprint, evaluations=res.curve.evaluations, own_samples=own,
                            wall_time_s=res.wall_time_s, files=files, restarts=res.restarts,
                            learner_cpu_s=res.curve.learner_cpu_s)

    def _transfer_params(self, spec: RunSpec, report: Path) -> dict:
        t = spec.condition.transfer
        out = {"source_ns": SOURCE_NS, "target_ns": TARGET_NS, "source_arm": str(self.exp.source_arm_path),
               "target_arm": str(self.exp.target_arm_path), "method": t["method"], "at": t["at"],
               "source_samples": t["source_samples"] or 0, "seed": spec.seed, "report": str(report),
               "reply_timeout_s": self.exp.timeouts["reply_s"], "collection_retries": t["retries"],
               "oracle_threshold_m": t["oracle_threshold_m"] or 0.0, "mapping_params": yaml.safe_dump(t["params"] or {}).strip()}
        c = t.get("corruption")
        if c:
            out.update({"corruption.fraction": c["fraction"], "corruption.kind": c["kind"], "corruption.size": c["size"]})
        if t.get("trust"):
            out["support_quantile"] = t["trust"]["support_quantile"]
        return out

    # -- the whole experiment ------------------------------------------------------------------
    def run(self, on_result: Callable[[RunResult], None] | None = None, skip: frozenset[str] = frozenset()) -> list[RunResult]:
        """Every run of the experiment but those whose tag is in `skip` (kept by a resume)."""
        # This process's own nodes must see the node processes: widen OFF (the CI default) to LOCALHOST.
        if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF").upper() in ("", "OFF"):
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        dds.apply_to_this_process()
        self.prepare()
        if self.use_fork_server and self.fork_server is None:  # from this thread, which outlives the nodes
            try:
                self.fork_server = ForkServer(node_env(0), self.logs / "forkserver.log", label=str(self.logs),
                                              warm=[str(self.exp.target_arm_path)])
            except OSError as e:
                self.log(f"fork server unavailable ({e}); every node starts a new interpreter")
        try:
            return self._run(on_result, skip)
        finally:
            if self.fork_server is not None:
                self.fork_server.close()
                self.fork_server = None

    def _run(self, on_result, skip) -> list[RunResult]:
        results: list[RunResult] = []
        specs = [s for s in self.specs() if s.tag not in skip]
        source_errors: dict[int, str] = {}

        def finish(res: RunResult) -> None:
            results.append(res)
            if on_result is not None:
                on_result(res)

        if self.exp.needs_source:
            seeds = sorted({s.seed for s in specs if s.condition.uses_transfer})

            def pretrained(seed, outcome):
                if isinstance(outcome, BaseException):
                    source_errors[seed] = f"source pre-training failed: {outcome}"
            self.prefetch = learner_prefetch(min(self.exp.parallel, len(seeds)), self._prefetch_setting)
            self._pool(seeds, self.pretrain_source, pretrained)
        runnable = []
        for spec in specs:
            err = source_errors.get(spec.seed) if spec.condition.uses_transfer else None
            if err:
                finish(RunResult(spec, RunCurve(spec.condition.name, spec.run, spec.seed), 0.0,
                                 self.out / "samples" / f"{spec.tag}.db", error=err))
            else:
                runnable.append(spec)

        def ran(spec, outcome):
            if isinstance(outcome, BaseException):  # a bug, not a node failure: keep going, say it
                import traceback
                tb = "".join(traceback.format_exception(outcome)).strip()
                outcome = RunResult(spec, RunCurve(spec.condition.name, spec.run, spec.seed), 0.0,
                                    self.out / "samples" / f"{spec.tag}.db", error=f"internal error: {outcome}\n{tb}")
            finish(outcome)
        # as many side by side as there are runs to do, not more (a resume with one run left)
        self.prefetch = learner_prefetch(min(self.exp.parallel, len(runnable)), self._prefetch_setting)
        self._pool(runnable, self.run_one, ran)
        return results

    def _pool(self, items, fn, done) -> None:
        """fn(item) for every item, `parallel` at a time; done(item, result or exception)."""
        with ThreadPoolExecutor(max_workers=self.exp.parallel) as pool:
            todo = list(items)
            running = {}
            try:
                while todo or running:
                    while todo and len(running) < self.exp.parallel and not self.cancel.is_set():
                        item = todo.pop(0)
                        running[pool.submit(fn, item)] = item
                    if not running:
                        break
                    finished, _ = wait(running, timeout=0.2, return_when=FIRST_COMPLETED)
                    for f in finished:
                        item = running.pop(f)
                        exc = f.exception()
                        if isinstance(exc, Cancelled):
                            continue
                        done(item, exc if exc is not None else f.result())
            except KeyboardInterrupt:
                self.cancel.set()  # workers see it within a spin and stop their processes
                for f in list(running):
                    f.exception()
                raise


PREFETCH_CHOICES = ("auto", "on", "off")


def prefetch_setting() -> str:
    """KIN_PREFETCH: auto (the default, also when set but empty), on or off, in any case."""
    given = os.environ.get("KIN_PREFETCH", "")
    setting = given.strip().lower() or "auto"
    if setting not in PREFETCH_CHOICES:
        raise ConfigError("KIN_PREFETCH", given, ", ".join(PREFETCH_CHOICES))  # as the user typed it
    return setting


def learner_prefetch(side_by_side: int, setting: str = "auto") -> bool:
    """Whether learners prefetch (search ahead for the next command while the simulator works)
    when `side_by_side` runs share this machine. Prefetching shortens a run but costs CPU, so
    `auto` turns it off once there is a run per core and the sweep is bound by CPU
    (docs/results.md, "Speed"). It changes no command (tests/test_babbling.py)."""
    return side_by_side < available_cores() if setting == "auto" else setting == "on"


def _trust_params(trust: dict | None) -> dict:
    """The target learner's share of a transfer's trust block: its checks (kin_learner.trust)
    and its verification visits (babbling.verify); the support filter (support_quantile) is
    the transfer node's."""
    if not trust:
        return {}
    return {"trust.enabled": True, "babbling.verify": float(trust.get("verify", 0.0)),
            **{f"trust.{k}": (0 if v is None else v) for k, v in trust.items() if k not in ("support_quantile", "verify")}}


def _by_count(evaluations: list[Evaluation]) -> list[Evaluation]:
    """One evaluation per sample count, in order (a repeat after a restart counts once)."""
    return sorted({e.samples: e for e in evaluations}.values(), key=lambda e: e.samples)


def _own_count(path: Path, run: str, robot: str) -> int:
    from kin_learner.store import SampleStore

    try:
        with SampleStore(path, run=run, robot=robot) as s:
            return int((s.load()["origin"] == 0).sum())
    except Exception:
        return 0


__all__ = ["Orchestrator", "RunFailed", "RunResult", "RunSpec"]
