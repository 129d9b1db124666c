"""WPILib field layouts -> the package's tag frame: the axis mapping, the CLI, refusals."""

import json

import numpy as np
import pytest
from uncal_localizer.datasets import frc
from uncal_localizer.maps.landmark_map import LandmarkMap, MapError
from uncal_localizer.maps.wpilib_layout import (FRC_TAG_SIZE_M, load_layout, main, parse_layout,
                                                to_tag_definition, WPILIB_TO_TAG_FRAME, WpilibTag)

LAYOUT = frc.default_root() / 'layout' / '2024-crescendo.json'


def _layout(*tags) -> dict:
    """Return a layout document with tags (id, (x, y, z), (W, X, Y, Z))."""
    return {'tags': [{'ID': tag_id, 'pose': {
        'translation': dict(zip('xyz', position)),
        'rotation': {'quaternion': dict(zip('WXYZ', quaternion))}}}
        for tag_id, position, quaternion in tags], 'field': {'length': 16.5, 'width': 8.2}}


# A tag on the far wall x = 5 facing the origin (WPILib +X = field -x: yaw 180 deg), at 1 m.
FACING_ORIGIN = (3, (5.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))


def test_tag_axes_map_wpilib_x_out_of_the_face_z_up_to_package_z_out_y_up():
    tag = parse_layout(_layout(FACING_ORIGIN)).tags[0]
    definition = to_tag_definition(tag)
    rotation = definition.rotation
    # package z (out of the printed face) = WPILib X = towards the origin, y = up, and
    # x = the right of a viewer at the origin looking at the tag (along +x: right is -y).
    assert np.allclose(rotation[:, 2], [-1.0, 0.0, 0.0])
    assert np.allclose(rotation[:, 1], [0.0, 0.0, 1.0])
    assert np.allclose(rotation[:, 0], [0.0, -1.0, 0.0])
    assert np.allclose(tag.normal, [-1.0, 0.0, 0.0])
    assert np.isclose(np.linalg.det(WPILIB_TO_TAG_FRAME), 1.0)


def test_corners_are_where_a_viewer_facing_the_tag_sees_them():
    """Corner 1 top-left ... 4 bottom-left as seen from the origin, the detector's order."""
    definition = to_tag_definition(parse_layout(_layout(FACING_ORIGIN)).tags[0], 0.2)
    centre, *corners = definition.landmark_positions
    assert np.allclose(centre, [5.0, 0.0, 1.0])
    # seen from the origin looking along +x: left is +y, up is +z
    left_up = [(c[1] - centre[1], c[2] - centre[2]) for c in corners]
    assert np.allclose(left_up, [(0.1, 0.1), (-0.1, 0.1), (-0.1, -0.1), (0.1, -0.1)])


def test_default_size_and_selection_and_params_round_trip(tmp_path):
    document = _layout(FACING_ORIGIN, (8, (0.0, 5.0, 0.5), (0.7071068, 0.0, 0.0, -0.7071068)))
    path = tmp_path / 'layout.json'
    path.write_text(json.dumps(document))
    out = tmp_path / 'map.yaml'
    assert main([str(path), str(out), '--tags', '8']) == 0
    loaded = LandmarkMap.from_params_file(str(out))
    assert [t.tag_id for t in loaded.tags] == [8]
    assert loaded.tags[0].size == FRC_TAG_SIZE_M
    expected = load_layout(str(path)).to_landmark_map(tag_ids=[8])
    assert np.allclose(loaded.positions, expected.positions, atol=1e-9)
    # yaw -90 deg: WPILib X (out of the face) is field -y, towards the origin
    assert np.allclose(loaded.tags[0].rotation[:, 2], [0.0, -1.0, 0.0], atol=1e-6)


@pytest.mark.parametrize('document, match', [
    ({'tags': 3}, 'tags'),
    (_layout((1, (0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0))), 'norm'),
    (_layout((1, (0.0, float('nan'), 0.0), (1.0, 0.0, 0.0, 0.0))), 'non-finite'),
    (_layout((-1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))), 'ID'),
    (_layout(FACING_ORIGIN, FACING_ORIGIN), 'twice'),
    ({'tags': [{'ID': 1, 'pose': {}}]}, 'translation'),
])
def test_bad_layouts_are_refused_naming_the_entry(document, match):
    with pytest.raises(MapError, match=match):
        parse_layout(document)


def test_cli_reports_a_bad_file_and_unknown_tags(tmp_path, capsys):
    bad = tmp_path / 'bad.json'
    bad.write_text('{not json')
    assert main([str(bad), str(tmp_path / 'out.yaml')]) == 2
    assert 'cannot read a layout' in capsys.readouterr().err
    good = tmp_path / 'good.json'
    good.write_text(json.dumps(_layout(FACING_ORIGIN)))
    assert main([str(good), str(tmp_path / 'out.yaml'), '--tags', '4']) == 2
    assert 'not in the layout' in capsys.readouterr().err
    assert not (tmp_path / 'out.yaml').exists()


@pytest.mark.skipif(not LAYOUT.is_file(), reason=f'official layout absent: {LAYOUT}')
def test_official_2024_layout():
    """The real file: 16 tags; the blue speaker's tag 7 faces +x (into the field)."""
    layout = load_layout(str(LAYOUT))
    assert [t.tag_id for t in layout.tags] == list(range(1, 17))
    assert np.isclose(layout.field_length, 16.451) and np.isclose(layout.field_width, 8.211)
    tag7 = layout.tag(7)
    assert np.allclose(tag7.normal, [1.0, 0.0, 0.0], atol=1e-9)
    definition = to_tag_definition(tag7)
    assert np.allclose(definition.rotation[:, 2], [1.0, 0.0, 0.0], atol=1e-9)
    assert np.allclose(definition.rotation[:, 1], [0.0, 0.0, 1.0], atol=1e-9)
    landmark_map = layout.to_landmark_map()
    assert len(landmark_map) == 16 * 5
    assert isinstance(layout.tag(1), WpilibTag)
    with pytest.raises(KeyError, match='not in the layout'):
        layout.tag(17)
