"""Sample clouds: sensor_msgs/PointCloud2 with named fields, so RViz and Foxglove can draw a
sensorimotor database in task space.

Fields: x, y, z (end effector, m; z = 0 for planar arms), q0 .. q{d-1} (rad), index (insertion
order), origin (see kin_common.origins). Floats are FLOAT64 so nothing is lost in transit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField


@dataclass
class SampleBatch:
    q: np.ndarray  # (n, d)
    x: np.ndarray  # (n, m), m in {2, 3}
    index: np.ndarray  # (n,) int
    origin: np.ndarray  # (n,) int

    def __len__(self) -> int:
        return int(self.q.shape[0])


class CloudError(ValueError):
    """A PointCloud2 that is not a well-formed sample cloud."""


_TYPE_IDS = {("f", 8): PointField.FLOAT64, ("u", 4): PointField.UINT32, ("u", 1): PointField.UINT8}


def _type_id(dt: np.dtype) -> int:
    return _TYPE_IDS[(dt.kind, dt.itemsize)]


def _dtype(dof: int) -> np.dtype:
    names = ["x", "y", "z"] + [f"q{i}" for i in range(dof)] + ["index", "origin"]
    formats = ["<f8"] * (3 + dof) + ["<u4", "<u1"]
    return np.dtype({"names": names, "formats": formats})


def to_cloud(batch: SampleBatch, frame_id: str = "", stamp=None) -> PointCloud2:
    q = np.asarray(batch.q, dtype=float)
    if q.ndim != 2:
        raise CloudError(f"q must be (n, d), got shape {q.shape}")
    n, dof = q.shape
    dt = _dtype(dof)
    arr = np.zeros(n, dtype=dt)
    xs = np.asarray(batch.x, dtype=float).reshape(n, -1) if n else np.empty((0, 2))
    for j, c in enumerate("xyz"[: xs.shape[1]]):
        arr[c] = xs[:, j]
    for i in range(dof):
        arr[f"q{i}"] = q[:, i]
    arr["index"] = np.asarray(batch.index, dtype=np.uint32)
    arr["origin"] = np.asarray(batch.origin, dtype=np.uint8)
    fields = [PointField(name=name, offset=dt.fields[name][1], datatype=_type_id(dt.fields[name][0]), count=1)
              for name in dt.names]
    msg = PointCloud2(height=1, width=n, fields=fields, is_bigendian=False,
                      point_step=dt.itemsize, row_step=dt.itemsize * n, is_dense=True)
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.data = arr.tobytes()
    return msg


def from_cloud(msg: PointCloud2, dof: int | None = None) -> SampleBatch:
    """Decode a sample cloud; raise CloudError when its layout or values are not as expected."""
    names = [f.name for f in msg.fields]
    # isascii: str.isdigit() also accepts digits like '²' that int() refuses
    qs = sorted((n for n in names if n.startswith("q") and n[1:].isascii() and n[1:].isdigit()), key=lambda n: int(n[1:]))
    d = len(qs)
    if dof is not None and d != dof:
        raise CloudError(f"cloud has {d} joint fields; expected {dof}")
    if qs != [f"q{i}" for i in range(d)] or d == 0:
        raise CloudError(f"joint fields must be q0..q{{d-1}}, got {qs}")
    dt = _dtype(d)
    got = {f.name: (f.offset, f.datatype, f.count) for f in msg.fields}
    for name in dt.names:
        want = (dt.fields[name][1], _type_id(dt.fields[name][0]), 1)
        if got.get(name) != want:
            raise CloudError(f"field {name!r}: got {got.get(name)}, expected (offset, type, count) {want}")
    n = msg.width * msg.height
    if msg.is_bigendian or msg.point_step != dt.itemsize or len(msg.data) != n * dt.itemsize:
        raise CloudError(f"cloud data is {len(msg.data)} bytes for {n} points of {msg.point_step} bytes; expected {n * dt.itemsize}")
    arr = np.frombuffer(bytes(msg.data), dtype=dt, count=n)
    q = np.stack([arr[f"q{i}"] for i in range(d)], axis=1) if n else np.empty((0, d))
    x = np.stack([arr["x"], arr["y"]], axis=1) if n else np.empty((0, 2))
    return SampleBatch(q=q.astype(float), x=x.astype(float),
                       index=arr["index"].astype(np.int64), origin=arr["origin"].astype(np.int64))
