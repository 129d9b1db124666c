"""
WPILib AprilTag field layouts (FRC ``<year>-<game>.json``) -> the package's landmark map.

ROS-free. A layout JSON lists ``tags`` (``ID`` and ``pose``: ``translation`` x, y, z in
metres and ``rotation.quaternion`` W, X, Y, Z) in the field frame (origin at the blue
alliance wall corner, z up) and the ``field`` length and width. It does not give the tag
size: FRC tags since 2024 are 6.5 in (0.1651 m) black squares, the default here.

WPILib's tag frame has X out of the tag's face (towards a viewer reading it) and Z up, so
Y points to the viewer's right. The package's tag frame (:mod:`uncal_localizer.maps.landmark_map`)
has x to the viewer's right, y up and z out of the face. Hence, column by column,
x_pkg = Y_wpi, y_pkg = Z_wpi, z_pkg = X_wpi: R_field_pkg = R_field_wpi @ WPILIB_TO_TAG_FRAME.

Command line (also ``ros2 run uncal_localizer wpilib_layout``)::

    wpilib_layout 2024-crescendo.json landmarks.yaml [--tag-size 0.1651] [--tags 1,2,7]

writes a ROS 2 params file that the localizer reads with ``--params-file``.
"""

import argparse
from dataclasses import dataclass
import json
import math
import sys
from typing import Any, Iterable, List, Optional

import numpy as np

from .landmark_map import LandmarkMap, MapError, TagDefinition, write_params_file
from ..core.rotations import quaternion_to_rotation, rotation_to_quaternion

FRC_TAG_SIZE_M = 0.1651  # 6.5 in, the black square of FRC tags (2024 on)
# Columns: the package's tag axes x, y, z in WPILib tag coordinates (Y_wpi, Z_wpi, X_wpi).
WPILIB_TO_TAG_FRAME = np.array([[0.0, 0.0, 1.0],
                                [1.0, 0.0, 0.0],
                                [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class WpilibTag:
    """One layout entry: id, position (m) and WPILib tag orientation R_field_wpi."""

    tag_id: int
    position: np.ndarray
    rotation: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        """Return the unit vector out of the printed face (WPILib +X) in the field frame."""
        return self.rotation[:, 0].copy()


@dataclass(frozen=True)
class WpilibLayout:
    """A parsed layout: tags sorted by id and the field size (m)."""

    tags: tuple
    field_length: float
    field_width: float

    def tag(self, tag_id: int) -> WpilibTag:
        """Return the tag with this id, or raise KeyError naming the ids there are."""
        for tag in self.tags:
            if tag.tag_id == tag_id:
                return tag
        raise KeyError(f'tag {tag_id} is not in the layout (ids '
                       f'{[t.tag_id for t in self.tags]})')

    def to_landmark_map(self, tag_size: float = FRC_TAG_SIZE_M,
                        tag_ids: Optional[Iterable[int]] = None,
                        frame_id: str = 'map') -> LandmarkMap:
        """Return the tags (all, or ``tag_ids``) as a LandmarkMap in the package's tag frame."""
        wanted = None if tag_ids is None else {int(i) for i in tag_ids}
        if wanted is not None:
            missing = sorted(wanted - {t.tag_id for t in self.tags})
            if missing:
                raise MapError(f'tags {missing} are not in the layout')
        definitions = [to_tag_definition(tag, tag_size) for tag in self.tags
                       if wanted is None or tag.tag_id in wanted]
        ids = np.concatenate([t.landmark_ids for t in definitions]) if definitions else []
        positions = (np.concatenate([t.landmark_positions for t in definitions])
                     if definitions else np.zeros((0, 3)))
        return LandmarkMap(np.asarray(ids, dtype=np.int64), positions, frame_id=frame_id,
                           tags=tuple(definitions))


def to_tag_definition(tag: WpilibTag, size: float = FRC_TAG_SIZE_M) -> TagDefinition:
    """Return a WPILib tag as a TagDefinition (package tag frame, see the module doc)."""
    rotation = tag.rotation @ WPILIB_TO_TAG_FRAME
    return TagDefinition(tag.tag_id, size, tag.position, rotation_to_quaternion(rotation))


def parse_layout(document: Any, source: str = 'layout') -> WpilibLayout:
    """Validate a decoded layout JSON document; MapError names the bad entry."""
    if not isinstance(document, dict) or not isinstance(document.get('tags'), list):
        raise MapError(f'{source}: expected an object with a "tags" list (a WPILib layout)')
    field = document.get('field', {})
    try:
        length = float(field.get('length', math.nan))
        width = float(field.get('width', math.nan))
    except (AttributeError, TypeError, ValueError):
        raise MapError(f'{source}: "field" must hold numbers "length" and "width"') from None
    tags: List[WpilibTag] = []
    seen = set()
    for index, entry in enumerate(document['tags']):
        where = f'{source}: tags[{index}]'
        try:
            tag_id = entry['ID']
            translation = entry['pose']['translation']
            quaternion = entry['pose']['rotation']['quaternion']
            position = np.array([float(translation[k]) for k in 'xyz'])
            wxyz = np.array([float(quaternion[k]) for k in 'WXYZ'])
        except (KeyError, TypeError, ValueError) as error:
            raise MapError(f'{where}: expected ID, pose.translation.x/y/z and '
                           f'pose.rotation.quaternion.W/X/Y/Z ({error!r})') from None
        if isinstance(tag_id, bool) or not isinstance(tag_id, int) or tag_id < 0:
            raise MapError(f'{where}: ID {tag_id!r} must be an integer >= 0')
        if tag_id in seen:
            raise MapError(f'{where}: tag {tag_id} appears twice')
        seen.add(tag_id)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(wxyz))):
            raise MapError(f'{where}: tag {tag_id} pose has a non-finite value')
        norm = float(np.linalg.norm(wxyz))
        if abs(norm - 1.0) > 1e-3:
            raise MapError(f'{where}: tag {tag_id} quaternion has norm {norm:.6g}; expected 1')
        x, y, z, w = np.r_[wxyz[1:], wxyz[0]] / norm
        tags.append(WpilibTag(tag_id, position, quaternion_to_rotation(np.array([x, y, z, w]))))
    tags.sort(key=lambda t: t.tag_id)
    return WpilibLayout(tuple(tags), length, width)


def load_layout(path: str) -> WpilibLayout:
    """Read a WPILib layout JSON file (see :func:`parse_layout`)."""
    try:
        with open(path, encoding='utf-8') as stream:
            document = json.load(stream)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise MapError(f'{path}: cannot read a layout: {error}') from None
    return parse_layout(document, str(path))


def main(argv: Optional[List[str]] = None) -> int:
    """Convert a WPILib layout JSON to a ROS 2 params file for the localizer."""
    parser = argparse.ArgumentParser(
        prog='wpilib_layout', description='Convert a WPILib AprilTag field layout (JSON) '
        "into a ROS 2 params file with the localizer's tags.* map (package tag frame).")
    parser.add_argument('layout', help='WPILib layout JSON, e.g. 2024-crescendo.json')
    parser.add_argument('output', help='params YAML to write (atomically)')
    parser.add_argument('--tag-size', type=float, default=FRC_TAG_SIZE_M,
                        help='black-square edge in metres (default %(default)s: 6.5 in)')
    parser.add_argument('--tags', default='', help='comma-separated tag ids to keep '
                        '(default: all)')
    parser.add_argument('--frame-id', default='map', help='map_frame (default %(default)s)')
    parser.add_argument('--node-name', default='/**', help='params file section '
                        '(default %(default)s: every node)')
    args = parser.parse_args(argv)
    try:
        tag_ids = [int(t) for t in args.tags.split(',') if t.strip()] or None
    except ValueError:
        parser.error(f'--tags must be comma-separated integers; got {args.tags!r}')
    try:
        layout = load_layout(args.layout)
        landmark_map = layout.to_landmark_map(args.tag_size, tag_ids, args.frame_id)
        write_params_file(args.output, landmark_map, args.node_name)
    except (MapError, OSError) as error:
        print(f'wpilib_layout: {error}', file=sys.stderr)
        return 2
    print(f'wpilib_layout: wrote {len(landmark_map.tags)} tags '
          f'({len(landmark_map)} landmarks) to {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
