"""Transfer node: hands an experienced source robot's database to a target robot, mapped by
LPA (or PA, or the displacement field) fitted on correspondences collected the Makondo &
Rosman (2019) way.

  1. take the source's latched database (<source>/database);
  2. wait for the target to pause at T_guided (its latched <target>/database then holds its first
     T_guided babbling commands and reached positions);
  3. replay those commands on the source simulator (lockstep on <source>/joint_command; the
     source learner ignores replies it did not ask for, so its database is untouched);
  4. fit the mapping on z_s = (q, x_s), z_t = (q, x_t); map the source database;
  5. optionally corrupt a fraction of the mapped points (robustness studies) and/or keep only
     points whose true error is below a threshold (the oracle filter, simulation only);
  6. publish the batch, latched, on <target>/transferred_samples and write the quality report.
Any fault (no source, too few samples, a failed fit, the source vanishing) ends in an empty
batch (the "abandoned" signal: the target learns on alone), a log line and a /diagnostics ERROR.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.context import Context
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from kin_common import origins, qos
from kin_common.cloud import CloudError, SampleBatch, from_cloud, to_cloud
from kin_common.diagnostics import Counters, DiagnosticsPublisher
from kin_common.errors import ConfigError, KinError
from kin_common.lockstep import LockstepClient
from kin_common.params import declare
from kin_common.runner import run_node
from kin_sim.arm import load_arm
from kin_sim.node import frame_for
from kin_transfer.correspondence import build_pairs, source_commands
from kin_transfer.corruption import CORRUPTION_KINDS, corrupt, oracle_filter
from kin_transfer.mapping import MAPPERS, make_mapper
from kin_transfer.procrustes import join_joint
from kin_transfer.quality import error_summary, transfer_report
from kin_transfer.support import support_mask

WAITING, COLLECTING, DONE, ABANDONED = "waiting", "collecting", "done", "abandoned"
WINDOW = 32  # commands in flight on the source during collection


class TransferNode(Node):
    def __init__(self, context: Context | None = None, name: str = "transfer", namespace: str | None = None,
                 **node_kwargs):
        super().__init__(name, context=context, namespace=namespace, **node_kwargs)
        self.source_ns = declare(self, "source_ns", "/source", "namespace of the experienced robot").rstrip("/")
        self.target_ns = declare(self, "target_ns", "/target", "namespace of the learning robot").rstrip("/")
        self.source_arm = load_arm(declare(self, "source_arm", "configs/arms/three_link_source.yaml", "source arm YAML"))
        self.target_arm = load_arm(declare(self, "target_arm", "configs/arms/three_link_target.yaml", "target arm YAML"))
        self.method = declare(self, "method", "lpa", "mapping", choices=tuple(MAPPERS))
        self.t_guided = declare(self, "at", 900, "T_guided: target samples used as correspondences", lo=1, hi=10**9)
        self.source_samples = declare(self, "source_samples", 0, "source samples to map (0: all)", lo=0, hi=10**9)
        raw = declare(self, "mapping_params", "{}", "mapping hyper-parameters as a YAML mapping, e.g. '{c_min: 0.003}'")
        self.seed = declare(self, "seed", 0, "seed of the mapping fit and the corruption", lo=0, hi=2**31 - 1)
        self.report_path = declare(self, "report", "", "where to write the transfer report (JSON); '' for none")
        self.reply_timeout = declare(self, "reply_timeout_s", 2.0, "source simulator reply timeout (s)", lo=0.01, hi=600.0)
        self.collection_retries = declare(self, "collection_retries", 0,
                                          "times to start the correspondence replay again after the source stops answering",
                                          lo=0, hi=100)
        self.retry_delay = declare(self, "retry_delay_s", 2.0, "wait before a replay is started again (s)", lo=0.0, hi=3600.0)
        self.source_timeout = declare(self, "source_timeout_s", 120.0, "give up waiting for the source database (s)", lo=0.1, hi=1e6)
        self.oracle = declare(self, "oracle_threshold_m", 0.0, "keep mapped points with true error below this (0: off)", lo=0.0, hi=1.0)
        self.support_quantile = declare(self, "support_quantile", 0.0, "keep mapped points inside the LPA mixture's "
                                        "support: log-density above this quantile of the pairs' (0: off; kin_transfer.support)",
                                        lo=0.0, hi=0.999)
        self.c_fraction = declare(self, "corruption.fraction", 0.0, "share of mapped points to corrupt", lo=0.0, hi=1.0)
        self.c_kind = declare(self, "corruption.kind", "gaussian_x", "how to corrupt", choices=CORRUPTION_KINDS)
        self.c_size = declare(self, "corruption.size", 0.05, "corruption noise std (m or rad)", lo=0.0, hi=100.0)
        period = declare(self, "diagnostics_period", 1.0, "seconds between /diagnostics", lo=0.05, hi=3600.0)
        try:
            params = yaml.safe_load(raw) or {}
        except yaml.YAMLError:
            params = None
        if not isinstance(params, dict):
            raise ConfigError("mapping_params", raw, "a YAML mapping such as '{c_min: 0.003, n_min: 12}'")
        params.setdefault("source_dof", self.source_arm.dof)
        params.setdefault("target_dof", self.target_arm.dof)
        if self.method in ("lpa", "displacement"):  # k-means and EM; the kernel fit's restarts
            params.setdefault("random_state", self.seed)
        self.mapper = make_mapper(self.method, **params)
        if self.support_quantile > 0 and self.method != "lpa":
            raise ConfigError("support_quantile", self.support_quantile,
                              f"0 with method {self.method} (no mixture to judge the support by)")

        self.counters = Counters("rejected_clouds", "pairs_collected", "mapped_points", "published_points",
                                 "collection_retries")
        self.state, self.reason = WAITING, ""
        self.source_db: SampleBatch | None = None
        self.guided: SampleBatch | None = None
        self.report: dict | None = None
        self._x_source: dict[int, np.ndarray] = {}
        self._queue: list[int] = []
        self._started = time.monotonic()
        self.lock = LockstepClient(self, self.source_arm.dof, self.source_arm.joint_names, prefix=self.source_ns,
                                   on_done=self._on_source_reply, on_failed=self._on_source_lost,
                                   timeout_s=self.reply_timeout, retries=3, counters=self.counters)
        self._out = self.create_publisher(PointCloud2, f"{self.target_ns}/transferred_samples", qos.LATCHED)
        self.create_subscription(PointCloud2, f"{self.source_ns}/database", self._on_source_db, qos.LATCHED)
        self.create_subscription(PointCloud2, f"{self.target_ns}/database", self._on_target_db, qos.LATCHED)
        self._pause_client = self.create_client(Trigger, f"{self.source_ns}/learner/pause")
        self.diagnostics = DiagnosticsPublisher(self, self.counters, period, self._status)
        self.create_timer(0.5, self._check_source_timeout)
        self.get_logger().info(f"{self.method.upper()} transfer {self.source_ns} -> {self.target_ns} at {self.t_guided} samples")

    # -- inputs ---------------------------------------------------------------------------------
    def _decode(self, msg: PointCloud2, dof: int, what: str) -> SampleBatch | None:
        try:
            b = from_cloud(msg, dof=dof)
        except CloudError as e:
            self.counters.inc("rejected_clouds")
            self.get_logger().warn(f"{what} rejected: {e}", throttle_duration_sec=1.0)
            return None
        ok = np.all(np.isfinite(b.q), axis=1) & np.all(np.isfinite(b.x), axis=1)
        if not np.all(ok):
            self.counters.inc("rejected_clouds")
            self.get_logger().warn(f"{what} rejected: {int((~ok).sum())} non-finite rows", throttle_duration_sec=1.0)
            return None
        return b

    def _on_source_db(self, msg: PointCloud2) -> None:
        if self.state != WAITING:
            return
        b = self._decode(msg, self.source_arm.dof, "source database")
        if b is not None:
            own = b.origin == origins.OWN
            self.source_db = SampleBatch(b.q[own], b.x[own], b.index[own], b.origin[own])
            self._maybe_collect()

    def _on_target_db(self, msg: PointCloud2) -> None:
        if self.state != WAITING:
            return
        b = self._decode(msg, self.target_arm.dof, "target database")
        if b is None:
            return
        own = np.flatnonzero(b.origin == origins.OWN)
        if own.size >= self.t_guided:
            first = own[np.argsort(b.index[own])][: self.t_guided]
            self.guided = SampleBatch(b.q[first], b.x[first], b.index[first], b.origin[first])
            self._maybe_collect()

    def _check_source_timeout(self) -> None:
        if self.state == WAITING and self.guided is not None and self.source_db is None \
                and time.monotonic() - self._started > self.source_timeout:
            self._abandon(f"no source database on {self.source_ns}/database within {self.source_timeout:.0f} s")

    # -- correspondence collection ----------------------------------------------------------
    def _maybe_collect(self) -> None:
        if self.state != WAITING or self.source_db is None or self.guided is None:
            return
        if len(self.source_db) == 0:
            self._abandon("the source database is empty")
            return
        try:
            self._q_source = source_commands(self.guided.q, self.source_arm.dof,
                                             lower=self.source_arm.lower, upper=self.source_arm.upper)
        except KinError as e:
            self._abandon(str(e))
            return
        if self._pause_client.service_is_ready():  # best effort: the source should not babble meanwhile
            self._pause_client.call_async(Trigger.Request())
        self.state = COLLECTING
        self._t_collect = time.monotonic()
        self._queue = list(range(len(self._q_source)))
        self._tag_to_row: dict[int, int] = {}
        self.get_logger().info(f"replaying {len(self._queue)} target commands on {self.source_ns}")
        self._pump()

    def _pump(self) -> None:
        while self._queue and self.lock.busy < WINDOW:
            row = self._queue.pop(0)
            self._tag_to_row[self.lock.send(self._q_source[row])] = row

    def _on_source_reply(self, tag: int, q: np.ndarray, q_reached: np.ndarray, x: np.ndarray) -> None:
        row = self._tag_to_row.pop(tag, None)
        if self.state != COLLECTING or row is None:
            return  # a reply to a command of an earlier, abandoned replay
        self._x_source[row] = x
        self.counters.inc("pairs_collected")
        if len(self._x_source) == len(self._q_source):
            self._fit_and_publish()
        else:
            self._pump()

    def _on_source_lost(self, tag: int, q: np.ndarray) -> None:
        if self.state != COLLECTING:
            return
        self.lock.cancel_all()
        what = (f"the source simulator stopped answering after {len(self._x_source)} of "
                f"{len(self._q_source)} correspondence commands")
        if self.collection_retries > 0:
            self.collection_retries -= 1
            self.counters.inc("collection_retries")
            self.get_logger().warn(f"{what}; replaying them again in {self.retry_delay:.1f} s")
            self.state, self._x_source, self._queue = WAITING, {}, []
            timer = None

            def again():
                timer.cancel()
                self._maybe_collect()
            timer = self.create_timer(max(self.retry_delay, 0.01), again)
            return
        self._abandon(what)

    # -- fit, map, publish ----------------------------------------------------------------------
    def _fit_and_publish(self) -> None:
        rows = np.arange(len(self._q_source))
        xs = np.stack([self._x_source[r] for r in rows])
        zs, zt = build_pairs(self.guided.q, self.guided.x, xs, q_source=self._q_source)
        src = self.source_db
        n_map = len(src) if not self.source_samples else min(self.source_samples, len(src))
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                self.mapper.fit(zs, zt)
            for w in caught:
                self.get_logger().warn(f"mapping fit: {w.message}")
            t0 = time.perf_counter()
            q_map, x_map = self.mapper.transform_qx(src.q[:n_map], src.x[:n_map])
            map_time = time.perf_counter() - t0
        except (KinError, ValueError, np.linalg.LinAlgError) as e:
            self._abandon(f"{self.method} fit failed: {e}")
            return
        self.counters.inc("mapped_points", n_map)
        report = transfer_report(q_map, x_map, self.target_arm, method=self.method, pairs=len(zs),
                                 fit_time_s=float(self.mapper.fit_time_s_), map_time_s=map_time, model=self.mapper,
                                 extra={"status": DONE, "source_samples": int(len(src)),
                                        "collection_time_s": time.monotonic() - self._t_collect})
        corrupted = np.zeros(n_map, dtype=bool)
        if self.c_fraction > 0:
            c = corrupt(q_map, x_map, self.c_fraction, self.seed + 17, kind=self.c_kind, size=self.c_size)
            q_map, x_map, corrupted = c.q, c.x, c.mask
        report["corruption"] = {"fraction": self.c_fraction, "kind": self.c_kind, "size": self.c_size,
                                "corrupted_points": int(corrupted.sum()),
                                "corrupted_indices": np.flatnonzero(corrupted).tolist()}
        keep = np.ones(n_map, dtype=bool)
        if self.support_quantile > 0:  # judged on the source points, before any corruption
            inside, threshold = support_mask(self.mapper, zs, join_joint(src.q[:n_map], src.x[:n_map]),
                                             self.support_quantile)
            keep &= inside
            report["support"] = {"quantile": self.support_quantile, "log_density_threshold": threshold,
                                 "kept": int(inside.sum()), "share_kept": float(inside.mean()) if n_map else 0.0,
                                 **_kept_quality(q_map[inside], x_map[inside], self.target_arm)}
        if self.oracle > 0:
            keep &= oracle_filter(q_map, x_map, self.target_arm, threshold=self.oracle).kept
        report["oracle"] = {"threshold_m": self.oracle or None, "kept": int(keep.sum()),
                            "share_kept": float(keep.mean()) if n_map else 0.0}
        report["published_points"] = int(keep.sum())
        batch = SampleBatch(q=q_map[keep], x=x_map[keep], index=np.flatnonzero(keep),
                            origin=np.full(int(keep.sum()), origins.TRANSFERRED))
        self.report = report
        self._write_report()
        self._out.publish(to_cloud(batch, frame_for(self.target_ns, self.target_arm.base_frame),
                                   self.get_clock().now().to_msg()))
        self.counters.inc("published_points", len(batch))
        self.state = DONE
        self.get_logger().info(f"published {len(batch)} mapped samples; {100 * (report['share_within_0_01_m'] or 0):.1f}% "
                               f"within 0.01 m; fit {report['fit_time_s']:.2f} s")

    def _abandon(self, reason: str) -> None:
        self.state, self.reason = ABANDONED, reason
        self.get_logger().error(f"transfer abandoned: {reason}")
        self.report = {"method": self.method, "status": ABANDONED, "reason": reason, "pairs": len(self._x_source),
                       "mapped_points": 0, "share_within_0_01_m": None}
        self._write_report()
        empty = SampleBatch(np.empty((0, self.target_arm.dof)), np.empty((0, 2)), np.empty(0), np.empty(0))
        self._out.publish(to_cloud(empty, f"abandoned: {reason}"[:200], self.get_clock().now().to_msg()))
        self.diagnostics.publish()

    def _write_report(self) -> None:
        if self.report_path:
            p = Path(self.report_path)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(self.report, indent=2) + "\n")

    def _status(self):
        if self.state == ABANDONED:
            return DiagnosticStatus.ERROR, f"abandoned: {self.reason}", {"state": self.state}
        share = (self.report or {}).get("share_within_0_01_m")
        return DiagnosticStatus.OK, self.state, {"state": self.state, "share_within_0_01_m": share}


def _kept_quality(q, x, arm) -> dict:
    """True errors of the points a filter kept (simulation only: for the report, never used to
    decide anything)."""
    from kin_transfer.corruption import true_errors

    e = true_errors(q, x, arm) if len(q) else np.empty(0)
    return {"kept_error_m": error_summary(e), "kept_share_within_0_005_m": float((e < 0.005).mean()) if e.size else None}


def main(argv: list[str] | None = None) -> int:
    return run_node(lambda ctx: TransferNode(context=ctx), argv)


if __name__ == "__main__":
    raise SystemExit(main())
