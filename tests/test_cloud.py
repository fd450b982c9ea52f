import numpy as np
import pytest
from sensor_msgs.msg import PointField

from kin_common.cloud import CloudError, SampleBatch, from_cloud, to_cloud


def batch(n=5, d=3, seed=0):
    rng = np.random.default_rng(seed)
    return SampleBatch(q=rng.normal(size=(n, d)), x=rng.normal(size=(n, 2)), index=np.arange(n) + 7,
                       origin=np.array([0, 1, 2, 1, 0][:n]))


def test_round_trip_is_exact_and_fields_are_named():
    b = batch()
    msg = to_cloud(b, frame_id="target/base")
    assert [f.name for f in msg.fields] == ["x", "y", "z", "q0", "q1", "q2", "index", "origin"]
    assert msg.fields[0].datatype == PointField.FLOAT64 and msg.fields[-1].datatype == PointField.UINT8
    assert msg.width == 5 and msg.header.frame_id == "target/base"
    back = from_cloud(msg, dof=3)
    assert np.array_equal(back.q, b.q) and np.array_equal(back.x, b.x)
    assert back.index.tolist() == b.index.tolist() and back.origin.tolist() == b.origin.tolist()


def test_empty_batch_round_trips():
    msg = to_cloud(SampleBatch(np.empty((0, 2)), np.empty((0, 2)), np.empty(0), np.empty(0)))
    back = from_cloud(msg, dof=2)
    assert len(back) == 0 and back.q.shape == (0, 2)


def test_wrong_dof_is_rejected():
    with pytest.raises(CloudError, match="3 joint fields; expected 2"):
        from_cloud(to_cloud(batch()), dof=2)


def test_truncated_data_is_rejected():
    msg = to_cloud(batch())
    msg.data = bytes(msg.data)[:-3]
    with pytest.raises(CloudError, match="bytes"):
        from_cloud(msg)


def test_wrong_field_type_is_rejected():
    msg = to_cloud(batch())
    msg.fields[3].datatype = PointField.FLOAT32
    with pytest.raises(CloudError, match="q0"):
        from_cloud(msg)
