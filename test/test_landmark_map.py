"""Landmark map: validation messages, lookup, tag geometry, params files and atomic writes."""

import os
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter, parameter_dict_from_yaml_file
from uncal_localizer.files import atomic_file
from uncal_localizer.maps.landmark_map import (LandmarkMap, load_params_file, MapError,
                                               TagDefinition, write_params_file)
import yaml

CONFIG = Path(__file__).resolve().parent.parent / 'config'
S = 0.5 ** 0.5
WEST = [0.0, 3.0, 1.5, 0.5, 0.5, 0.5, 0.5]  # on the west wall x = 0, facing +x


def simple(**kwargs):
    """Build a map of ids 1..3 at known places plus whatever tags kwargs give."""
    return LandmarkMap.from_parameters([3, 1, 2], [3.0, 0, 0, 1.0, 0, 0, 2.0, 0, 0], **kwargs)


def write_yaml(path, text):
    """Write a params file and return its path as str."""
    path.write_text(text)
    return str(path)


def test_sorted_and_lookup():
    m = simple()
    assert m.ids.tolist() == [1, 2, 3] and m.positions[:, 0].tolist() == [1.0, 2.0, 3.0]
    index, found = m.lookup([3, 99, 1, -5, 2, 3])
    assert found.tolist() == [True, False, True, False, True, True]
    assert index.tolist() == [2, -1, 0, -1, 1, 2]
    np.testing.assert_array_equal(m.positions[index[found], 0], [3.0, 1.0, 2.0, 3.0])
    index, found = m.lookup(np.zeros(0, dtype=np.int64))
    assert index.shape == (0,) and found.shape == (0,)
    assert not m.ids.flags.writeable and not m.positions.flags.writeable
    empty = LandmarkMap(np.zeros(0, np.int64), np.zeros((0, 3)))
    index, found = empty.lookup([1, 2])
    assert index.tolist() == [-1, -1] and not found.any()


def test_lookup_matches_dictionary_on_a_big_map():
    rng = np.random.default_rng(3)
    ids = rng.choice(10 ** 9, size=20_000, replace=False)
    m = LandmarkMap(ids, rng.normal(size=(20_000, 3)))
    query = np.concatenate([ids[:500], rng.integers(0, 10 ** 9, 500), [10 ** 12, 0]])
    index, found = m.lookup(query)
    table = {int(i): row for row, i in enumerate(m.ids)}
    assert found.tolist() == [int(q) in table for q in query]
    assert all(index[k] == table[int(q)] for k, q in enumerate(query) if found[k])


def test_tag_expansion_on_a_rotated_tag():
    m = LandmarkMap.from_parameters([], [], tag_ids=[4], tag_sizes=[0.2], tag_poses=WEST)
    assert m.ids.tolist() == [40, 41, 42, 43, 44]
    # A viewer in the room faces -x with z up, so their right is +y.
    np.testing.assert_allclose(m.positions, [
        [0.0, 3.0, 1.5], [0.0, 2.9, 1.6], [0.0, 3.1, 1.6], [0.0, 3.1, 1.4], [0.0, 2.9, 1.4]],
        atol=1e-12)
    tag = m.tags[0]
    np.testing.assert_allclose(tag.rotation @ [0, 0, 1.0], [1, 0, 0], atol=1e-12)


def project(points, camera, forward, up, focal=600.0, centre=(320.0, 240.0)):
    """Project map points with a pinhole camera at ``camera`` looking along ``forward``."""
    z = np.asarray(forward, float) / np.linalg.norm(forward)
    y = -np.asarray(up, float)
    y -= z * (y @ z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    cam = (points - camera) @ np.stack([x, y, z]).T
    assert np.all(cam[:, 2] > 0)
    return focal * cam[:, :2] / cam[:, 2:] + centre


def test_tags_example_corners_appear_in_aruco_order_in_an_image():
    """From the room centre, each wall tag's corners 1..4 are TL, TR, BR, BL in the image."""
    m = LandmarkMap.from_params_file(str(CONFIG / 'tags_example.yaml'))
    camera = np.array([3.0, 3.0, 1.4])
    for tag in m.tags:
        pixels = project(tag.landmark_positions, camera, tag.position - camera, [0, 0, 1.0])
        tl, tr, br, bl = pixels[1:]
        assert tl[0] < tr[0] and bl[0] < br[0] and tl[1] < bl[1] and tr[1] < br[1]
        # The centre is where the diagonals cross (perspective keeps incidence).
        for a, b in ((tl, br), (tr, bl)):
            d, e = b - a, pixels[0] - a
            assert abs(d[0] * e[1] - d[1] * e[0]) < 1e-6 * np.linalg.norm(d) ** 2
        edges = np.linalg.norm(tag.landmark_positions[[1, 2, 3, 4]]
                               - tag.landmark_positions[[2, 3, 4, 1]], axis=1)
        np.testing.assert_allclose(edges, tag.size)


def test_config_landmarks_file():
    m = LandmarkMap.from_params_file(str(CONFIG / 'landmarks.yaml'))
    assert len(m) == 24 and m.ids.tolist() == list(range(1, 25)) and m.frame_id == 'map'
    assert m.positions.min(axis=0).tolist() == [0.0, 0.0, 0.2]
    assert m.positions.max(axis=0).tolist() == [6.0, 6.0, 2.4]
    # Each wall's six points span 3-D (not coplanar), so one wall in view suffices.
    for group in range(4):
        block = m.positions[6 * group:6 * group + 6]
        assert np.linalg.svd(block - block.mean(axis=0), compute_uv=False)[2] > 0.1
    assert m.positions[:, 2].std() > 0.5
    types = {k: Parameter.from_parameter_msg(v).type_ for k, v in parameter_dict_from_yaml_file(
        str(CONFIG / 'landmarks.yaml'), use_wildcard=True).items()}
    assert types['landmarks.ids'] == Parameter.Type.INTEGER_ARRAY
    assert types['landmarks.positions'] == Parameter.Type.DOUBLE_ARRAY


def test_config_tags_example_file():
    m = LandmarkMap.from_params_file(str(CONFIG / 'tags_example.yaml'), node_name='/x/loc')
    assert len(m.tags) == 4 and len(m) == 20
    assert m.ids.tolist() == [10 * t + k for t in range(4) for k in range(5)]
    for tag in m.tags:
        assert abs(np.linalg.norm(tag.quaternion) - 1.0) < 1e-15
        assert np.all((tag.landmark_positions >= -1e-9) & (tag.landmark_positions <= 6 + 1e-9))


def test_round_trip_write_load(tmp_path):
    m = simple(tag_ids=[7, 9], tag_sizes=[0.1, 0.25],
               tag_poses=WEST + [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0], frame_id='world')
    path = str(tmp_path / 'map.yaml')
    write_params_file(path, m, extra={'model': 'free', 'solver': {'iterations': 20}})
    back = LandmarkMap.from_params_file(path)
    np.testing.assert_array_equal(back.ids, m.ids)
    np.testing.assert_array_equal(back.positions, m.positions)
    assert back.frame_id == 'world' and [t.tag_id for t in back.tags] == [7, 9]
    params = load_params_file(path)
    assert params['model'] == 'free' and params['solver.iterations'] == 20
    assert params['landmarks.ids'] == [1, 2, 3] and params['tags.sizes'] == [0.1, 0.25]
    types = {k: Parameter.from_parameter_msg(v).type_ for k, v in
             parameter_dict_from_yaml_file(path, use_wildcard=True).items()}
    assert types['landmarks.positions'] == Parameter.Type.DOUBLE_ARRAY
    assert types['tags.ids'] == Parameter.Type.INTEGER_ARRAY
    assert types['tags.poses'] == Parameter.Type.DOUBLE_ARRAY


def test_round_trip_of_a_triangulated_map_with_named_node(tmp_path):
    rng = np.random.default_rng(0)
    m = LandmarkMap(rng.permutation(100)[:30], rng.normal(size=(30, 3)) * 3)
    path = str(tmp_path / 'built.yaml')
    write_params_file(path, m, node_name='/robot/localizer')
    assert 'tags' not in yaml.safe_load(open(path))['/robot/localizer']['ros__parameters']
    back = LandmarkMap.from_params_file(path, node_name='localizer')
    np.testing.assert_array_equal(back.positions, m.positions)
    with pytest.raises(MapError, match="no ros__parameters for node '/other/localizer'"):
        load_params_file(path, node_name='/other/localizer')


def test_write_refuses_clashing_extra(tmp_path):
    with pytest.raises(MapError, match="extra parameter 'landmarks.ids' clashes"):
        write_params_file(str(tmp_path / 'm.yaml'), simple(), extra={'landmarks': {'ids': 1}})
    assert os.listdir(tmp_path) == []


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / 'map.yaml'
    write_params_file(str(path), simple())
    os.chmod(path, 0o640)
    before = path.read_bytes()
    # PyYAML streams the document; the object below fails half way through the dump.
    with pytest.raises(yaml.representer.RepresenterError):
        write_params_file(str(path), simple(), extra={'zzz': object()})
    assert path.read_bytes() == before and os.listdir(tmp_path) == ['map.yaml']
    write_params_file(str(path), LandmarkMap([5], [[1.0, 2.0, 3.0]]))
    assert LandmarkMap.from_params_file(str(path)).ids.tolist() == [5]
    assert os.stat(path).st_mode & 0o777 == 0o640


def test_atomic_write_keeps_the_old_file_when_fsync_fails(tmp_path, monkeypatch):
    path = tmp_path / 'map.yaml'
    write_params_file(str(path), simple())
    before = path.read_bytes()

    def broken_fsync(handle):
        raise OSError('disk full')

    monkeypatch.setattr(atomic_file.os, 'fsync', broken_fsync)
    with pytest.raises(OSError, match='disk full'):
        write_params_file(str(path), LandmarkMap([5], [[1.0, 2.0, 3.0]]))
    assert path.read_bytes() == before and os.listdir(tmp_path) == ['map.yaml']


@pytest.mark.parametrize('kwargs, message', [
    ({'ids': list(range(10)), 'positions': [0.0] * 31},
     r'landmarks.positions has 31 values; expected 3 per id for 10 ids = 30'),
    ({'ids': [3, 17], 'positions': [0.0, 0, 0, 1.0, float('nan'), 2.0]},
     r'landmarks.positions\[4\] \(id 17, y\) is nan'),
    ({'ids': [1, 2], 'positions': [0.0, 0, 0, 1.0, 2.0, float('inf')]},
     r'landmarks.positions\[5\] \(id 2, z\) is inf'),
    ({'ids': [1, 2, 3, 42], 'positions': [0.0] * 12, 'tag_ids': [4], 'tag_sizes': [0.2],
      'tag_poses': WEST}, r'id 42 appears twice: landmarks.ids\[3\] and tag 4 corner 2'),
    ({'ids': [40], 'positions': [0.0] * 3, 'tag_ids': [4], 'tag_sizes': [0.2], 'tag_poses': WEST},
     r'id 40 appears twice: landmarks.ids\[0\] and tag 4 centre'),
    ({'ids': [5, 6, 5], 'positions': [0.0] * 9},
     r'id 5 appears twice: landmarks.ids\[0\] and landmarks.ids\[2\]'),
    ({'ids': [1, -5], 'positions': [0.0] * 6}, r'landmarks.ids\[1\] is -5; ids must be >= 0'),
    ({'ids': [1, 2.5], 'positions': [0.0] * 6}, r'landmarks.ids\[1\] is 2.5; expected an integ'),
    ({'ids': [1, True], 'positions': [0.0] * 6}, r'landmarks.ids\[1\] is True; expected an'),
    ({'ids': [1], 'positions': [0.0, 'a', 0.0]}, r"landmarks.positions\[1\] is 'a'; expected"),
    ({'ids': '123', 'positions': []}, r"landmarks.ids is '123'; expected a list"),
    ({'ids': [], 'positions': [], 'tag_ids': [4, 5], 'tag_sizes': [0.2], 'tag_poses': WEST * 2},
     r'tags.sizes has 1 values; expected 1 per tag for 2 tags = 2'),
    ({'ids': [], 'positions': [], 'tag_ids': [4], 'tag_sizes': [0.2], 'tag_poses': WEST[:6]},
     r'tags.poses has 6 values; expected 7 per tag for 1 tags = 7'),
    ({'ids': [], 'positions': [], 'tag_ids': [4], 'tag_sizes': [0.0], 'tag_poses': WEST},
     r'tags.sizes\[0\] \(tag 4\) is 0.0; tag sizes must be > 0 metres'),
    ({'ids': [], 'positions': [], 'tag_ids': [4], 'tag_sizes': [-0.1], 'tag_poses': WEST},
     r'tags.sizes\[0\] \(tag 4\) is -0.1'),
    ({'ids': [], 'positions': [], 'tag_ids': [-1], 'tag_sizes': [0.1], 'tag_poses': WEST},
     r'tags.ids\[0\] is -1; tag ids must be in 0\.\.'),
    ({'ids': [], 'positions': [], 'tag_ids': [4, 4], 'tag_sizes': [0.1, 0.1],
      'tag_poses': WEST * 2},
     r'tag 4 appears twice: tags.ids\[0\] and tags.ids\[1\]'),
    ({'ids': [], 'positions': [], 'tag_ids': [1, 4], 'tag_sizes': [0.1, 0.1],
      'tag_poses': WEST + [0.0, 0, 0, 0, 0, 0, 0.5]},
     r'tags.poses\[10:14\] \(tag 4\) quaternion has norm 0.5; expected 1 within 0.001'),
    ({'ids': [], 'positions': [], 'tag_ids': [4], 'tag_sizes': [0.1],
      'tag_poses': [0.0, float('nan'), 0, 0, 0, 0, 1]},
     r'tags.poses\[1\] \(tag 4, y\) is nan'),
    ({'ids': [], 'positions': []}, r'the map has 0 landmarks; at least 1 required'),
    ({'ids': [1, 2], 'positions': [0.0] * 6, 'min_landmarks': 6},
     r'the map has 2 landmarks; at least 6 required'),
])
def test_validation_errors_name_the_entry(kwargs, message):
    with pytest.raises(MapError, match=message):
        LandmarkMap.from_parameters(**kwargs)


def test_quaternion_near_unit_is_normalised():
    pose = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0009]
    m = LandmarkMap.from_parameters([], [], tag_ids=[1], tag_sizes=[0.1], tag_poses=pose)
    assert m.tags[0].quaternion.tolist() == [0.0, 0.0, 0.0, 1.0]


def test_parameter_containers_from_rclpy():
    import array
    m = LandmarkMap.from_parameters(array.array('q', [2, 1]), array.array('d', [0.0] * 6),
                                    array.array('q'), array.array('d'), None)
    assert m.ids.tolist() == [1, 2]
    m = LandmarkMap.from_parameters(np.array([7]), np.array([1.0, 2.0, 3.0]))
    assert m.positions.tolist() == [[1.0, 2.0, 3.0]]


def test_direct_construction_is_validated():
    with pytest.raises(MapError, match=r'positions must have shape \(2, 3\)'):
        LandmarkMap([1, 2], np.zeros((3, 3)))
    with pytest.raises(MapError, match='id 1 appears more than once'):
        LandmarkMap([1, 1], np.zeros((2, 3)))
    with pytest.raises(MapError, match=r'positions\[0\] \(id 1, x\) is nan'):
        LandmarkMap([1], [[np.nan, 0, 0]])
    with pytest.raises(MapError, match=r'ids\[0\] is -1'):
        LandmarkMap([-1], [[0.0, 0, 0]])
    tag = TagDefinition(2, 0.1, np.zeros(3), np.array([0, 0, 0, 1.0]))
    with pytest.raises(MapError, match='tag 2: its five landmarks are not in the map'):
        LandmarkMap([20], [[0.0, 0, 0]], tags=(tag,))
    with pytest.raises(MapError, match='tag 2 quaternion has norm 2'):
        TagDefinition(2, 0.1, np.zeros(3), np.array([0, 0, 0, 2.0]))


def test_params_file_node_sections(tmp_path):
    text = """
/**:
  ros__parameters:
    map_frame: world
    landmarks: {ids: [1], positions: [0.0, 0.0, 0.0]}
localizer:
  ros__parameters:
    a: 1
/ns/localizer:
  ros__parameters:
    a: 2
    nested: {deeper: {value: x}}
ns2:
  localizer:
    ros__parameters:
      b: 3
/**/loc*:
  ros__parameters:
    c: 4
other:
  ros__parameters:
    a: 99
"""
    path = write_yaml(tmp_path / 'p.yaml', text)
    params = load_params_file(path, 'localizer')
    assert params['map_frame'] == 'world' and params['a'] == 2 and params['b'] == 3
    assert params['c'] == 4 and params['nested.deeper.value'] == 'x'
    assert params['landmarks.ids'] == [1]
    assert load_params_file(path, '/localizer')['a'] == 1
    params = load_params_file(path, '/ns2/localizer')
    assert 'a' not in params and params['b'] == 3 and 'nested.deeper.value' not in params
    assert load_params_file(path, 'other')['a'] == 99
    assert 'c' not in load_params_file(path, '/other')


def test_params_file_errors(tmp_path):
    with pytest.raises(MapError, match='not valid YAML'):
        load_params_file(write_yaml(tmp_path / 'a.yaml', 'a: [1, 2\n'))
    with pytest.raises(MapError, match='expected a mapping'):
        load_params_file(write_yaml(tmp_path / 'b.yaml', '- 1\n'))
    with pytest.raises(MapError, match=r"no ros__parameters for node 'localizer'; sections: "
                                       r"\['/other'\]"):
        load_params_file(write_yaml(tmp_path / 'c.yaml', 'other: {ros__parameters: {}}\n'))
    with pytest.raises(MapError, match='ros__parameters must be a mapping'):
        load_params_file(write_yaml(tmp_path / 'd.yaml', '/**: {ros__parameters: 3}\n'))
    path = write_yaml(tmp_path / 'e.yaml', '/**:\n  ros__parameters:\n    landmarks:\n'
                      '      ids: [1]\n      positions: [0, 1.5, 2.0]\n')
    with pytest.raises(MapError, match=r'landmarks.positions\[0\] is 0 \(an integer\); write '
                                       r'0.0'):
        LandmarkMap.from_params_file(path)
    path = write_yaml(tmp_path / 'f.yaml', '/**:\n  ros__parameters:\n    landmarks:\n'
                      '      ids: [1, 2]\n      positions: [0.0, 1.5, 2.0]\n')
    with pytest.raises(MapError, match=r'f.yaml: landmarks.positions has 3 values; expected 3 '
                                       r'per id for 2 ids = 6'):
        LandmarkMap.from_params_file(path)
    with pytest.raises(FileNotFoundError):
        load_params_file(str(tmp_path / 'missing.yaml'))
