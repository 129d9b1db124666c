"""Anonymous PointCloud2 detections (issue 19): no id field, id -1 (INT32), 0xFFFFFFFF."""

import numpy as np
import pytest
from test_detections_pointcloud import duck_cloud, make_cloud, pack

from uncal_localizer.detections.anonymous import decode_mixed_pointcloud
from uncal_localizer.detections.errors import MalformedMessageError
from uncal_localizer.detections.pointcloud import (decode_pointcloud, FLOAT32, FLOAT64, INT32,
                                                   UINT32)


@pytest.mark.parametrize('flavour', ['rclpy', 'rosbags'])
def test_int32_minus_one_is_anonymous_other_negatives_invalid(flavour):
    fields = [('id', 0, INT32), ('u', 4, FLOAT32), ('v', 8, FLOAT32)]
    values = {'id': [-1, 5, -1, 7, -3], 'u': [1, 2, 3, 4, 5], 'v': [10, 20, 30, 40, 50]}
    data, row_step = pack(fields, values, 12)
    msg = make_cloud(flavour, fields, data, 5, 12, row_step)
    mixed = decode_mixed_pointcloud(msg)
    assert mixed.identified.ids.tolist() == [5, 7]
    assert mixed.identified.dropped_invalid_id == 1
    np.testing.assert_array_equal(mixed.anonymous_pixels, [[1, 10], [3, 30]])
    assert mixed.anonymous_sigmas is None and mixed.dropped_anonymous == 0
    # the id-based decoder keeps its contract: the same cloud gives the same frame
    assert decode_pointcloud(msg).ids.tolist() == [5, 7]


@pytest.mark.parametrize('flavour', ['rclpy', 'rosbags'])
def test_uint32_all_ones_is_anonymous(flavour):
    fields = [('u', 0, FLOAT64), ('v', 8, FLOAT64), ('id', 16, UINT32)]
    values = {'id': np.array([0xFFFFFFFF, 4_000_000_000], np.uint64), 'u': [1.5, 2.5],
              'v': [3.5, 4.5]}
    data, row_step = pack(fields, values, 24, big_endian=True)
    mixed = decode_mixed_pointcloud(make_cloud(flavour, fields, data, 2, 24, row_step,
                                               big_endian=True))
    assert mixed.identified.ids.tolist() == [4_000_000_000]
    np.testing.assert_array_equal(mixed.anonymous_pixels, [[1.5, 3.5]])


def test_cloud_without_id_field_is_all_anonymous_and_bad_points_counted():
    fields = [('u', 0, FLOAT32), ('v', 4, FLOAT32), ('sigma', 8, FLOAT32)]
    values = {'u': [1, np.nan, 3, 4], 'v': [5, 6, 7, 8], 'sigma': [0.5, 1, 0, 2]}
    data, row_step = pack(fields, values, 12)
    mixed = decode_mixed_pointcloud(duck_cloud(fields, data, 4, 12, row_step))
    assert len(mixed.identified) == 0
    np.testing.assert_array_equal(mixed.anonymous_pixels, [[1, 5], [4, 8]])
    np.testing.assert_array_equal(mixed.anonymous_sigmas, [0.5, 2.0])
    assert mixed.dropped_anonymous == 2
    with pytest.raises(MalformedMessageError, match="missing field 'id'"):
        decode_pointcloud(duck_cloud(fields, data, 4, 12, row_step))


def test_layout_errors_are_refused_as_before():
    fields = [('u', 0, FLOAT32)]
    data, row_step = pack(fields, {'u': [1.0]}, 4)
    with pytest.raises(MalformedMessageError, match="missing field 'v'"):
        decode_mixed_pointcloud(duck_cloud(fields, data, 1, 4, row_step))
    fields = [('u', 0, FLOAT32), ('v', 4, FLOAT32)]
    data, row_step = pack(fields, {'u': [1.0], 'v': [2.0]}, 8)
    with pytest.raises(MalformedMessageError, match='data length'):
        decode_mixed_pointcloud(duck_cloud(fields, data[:-1], 1, 8, row_step))
    empty = decode_mixed_pointcloud(duck_cloud(fields, b'', 0, 8, 0))
    assert empty.anonymous_pixels.shape == (0, 2) and len(empty.identified) == 0
