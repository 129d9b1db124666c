"""
The known landmarks: ids and 3-D positions in the map frame, loaded from ROS 2 params YAML.

ROS-free (numpy and PyYAML only). Landmarks come from two parameter groups:

* ``landmarks.ids`` (integers >= 0) and ``landmarks.positions`` (flat x, y, z per id,
  metres, map frame);
* ``tags.ids``, ``tags.sizes`` (black-border edge length, metres) and ``tags.poses`` (flat
  x, y, z, qx, qy, qz, qw per tag: the tag frame in the map frame). Tag T expands to five
  landmarks with ids ``10*T + k``.

Tag frame: origin at the tag centre, x to the viewer's right and y up as seen by a viewer
facing the printed side, z out of the face toward the viewer. With h = size / 2 the five
points of tag T are, in the tag frame:

====  =============  ================  ==============================================
k     id             tag frame         where in an upright image of the tag
====  =============  ================  ==============================================
0     10*T           ( 0,  0, 0)       centre
1     10*T + 1       (-h, +h, 0)       top-left corner
2     10*T + 2       (+h, +h, 0)       top-right corner
3     10*T + 3       (+h, -h, 0)       bottom-right corner
4     10*T + 4       (-h, -h, 0)       bottom-left corner
====  =============  ================  ==============================================

"Upright" is the official image of the tag (AprilRobotics/apriltag-imgs, what people
print) for AprilTag families and OpenCV's marker image for ArUco dictionaries. The detector
node gives these corners in this order on every OpenCV (it re-labels OpenCV's AprilTag
corners, which are turned by 180 degrees; see uncal_localizer.vision.apriltag_orientation).
The AprilTag library orders corners the other way round (bottom-left, bottom-right,
top-right, top-left), so the apriltag adapter maps its corner i to k = 4 - i.
"""

from dataclasses import dataclass
import fnmatch
import math
import numbers
from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np
import yaml

from ..files.atomic_file import atomic_write
from ..files.yaml_text import safe_dump, safe_load

TAG_ID_STRIDE = 10
TAG_POINTS = 5
TAG_POINT_NAMES = ('centre', 'corner 1', 'corner 2', 'corner 3', 'corner 4')
QUATERNION_TOLERANCE = 1e-3
_AXES = ('x', 'y', 'z')
_POSE_NAMES = ('x', 'y', 'z', 'qx', 'qy', 'qz', 'qw')
_MAX_TAG_ID = (np.iinfo(np.int64).max - TAG_POINTS) // TAG_ID_STRIDE
_MAX_ID = np.iinfo(np.int64).max


class MapError(ValueError):
    """The landmark map is invalid; the message names the offending entry."""


def tag_landmark_ids(tag_ids: Iterable[int]) -> np.ndarray:
    """Return the (t, 5) landmark ids 10*T + k (k = 0 centre, 1..4 corners) of tags T."""
    tags = np.asarray(list(tag_ids), dtype=np.int64).reshape(-1, 1)
    return tags * TAG_ID_STRIDE + np.arange(TAG_POINTS, dtype=np.int64)


def tag_points_in_tag_frame(size: float) -> np.ndarray:
    """Return the (5, 3) centre and corners 1..4 of a tag of edge ``size`` in its own frame."""
    h = 0.5 * float(size)
    return np.array([[0.0, 0.0, 0.0], [-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def quaternion_matrix(quaternion: Sequence[float]) -> np.ndarray:
    """Return the rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(q) for q in quaternion)
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ])


@dataclass(frozen=True, eq=False)
class TagDefinition:
    """
    A square fiducial: id, black-border edge (m) and the tag frame's pose in the map.

    ``quaternion`` is (x, y, z, w); it is normalised if within 1e-3 of unit norm.
    """

    tag_id: int
    size: float
    position: np.ndarray
    quaternion: np.ndarray

    def __post_init__(self) -> None:
        """Validate and freeze, so the expansion below is always well defined."""
        if not _is_int(self.tag_id) or not 0 <= self.tag_id <= _MAX_TAG_ID:
            raise MapError(f'tag id {self.tag_id!r} must be an integer in 0..{_MAX_TAG_ID}')
        if not _is_real(self.size) or not math.isfinite(self.size) or self.size <= 0.0:
            raise MapError(f'tag {self.tag_id} size {self.size!r} must be > 0 metres')
        position = np.asarray(self.position, dtype=np.float64)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise MapError(f'tag {self.tag_id} position must be 3 finite numbers')
        quaternion = np.asarray(self.quaternion, dtype=np.float64)
        if quaternion.shape != (4,) or not np.all(np.isfinite(quaternion)):
            raise MapError(f'tag {self.tag_id} quaternion must be 4 finite numbers (x, y, z, w)')
        norm = float(np.linalg.norm(quaternion))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise MapError(f'tag {self.tag_id} quaternion has norm {norm:.6g}; expected 1 '
                           f'within {QUATERNION_TOLERANCE:g}')
        object.__setattr__(self, 'tag_id', int(self.tag_id))
        object.__setattr__(self, 'size', float(self.size))
        object.__setattr__(self, 'position', _frozen(position))
        object.__setattr__(self, 'quaternion', _frozen(quaternion / norm))

    @property
    def rotation(self) -> np.ndarray:
        """Return R with X_map = R X_tag + position."""
        return quaternion_matrix(self.quaternion)

    @property
    def landmark_ids(self) -> np.ndarray:
        """Return the five landmark ids 10*T + k."""
        return tag_landmark_ids([self.tag_id])[0]

    @property
    def landmark_positions(self) -> np.ndarray:
        """Return the (5, 3) map positions of the centre and corners 1..4."""
        return tag_points_in_tag_frame(self.size) @ self.rotation.T + self.position


@dataclass(frozen=True, eq=False)
class LandmarkMap:
    """
    Known landmarks sorted by id: ``ids`` int64 (m,), ``positions`` float64 (m, 3).

    ``tags`` records which landmarks came from tag definitions (their five points are in
    ``ids``), so :func:`write_params_file` can write them back as tags. ``anonymous_ids``
    (sorted int64, a subset of ``ids``) are the landmarks whose detections carry no id
    (issue 19: ``landmarks.anonymous_ids`` or ``landmarks.all_anonymous`` in the params
    file); they are found by association, the others by id.
    """

    ids: np.ndarray
    positions: np.ndarray
    frame_id: str = 'map'
    tags: tuple = ()
    anonymous_ids: Any = ()

    def __post_init__(self) -> None:
        """Validate, sort by id and freeze; lookups rely on the sort."""
        ids = np.asarray(self.ids)
        if ids.size == 0:
            ids = np.zeros(0, dtype=np.int64)
        if ids.ndim != 1 or ids.dtype.kind not in 'iu':
            raise MapError(f'ids must be a 1-D integer array; got shape {ids.shape}, '
                           f'dtype {ids.dtype}')
        if ids.dtype.kind == 'u' and ids.size and ids.max() > _MAX_ID:
            raise MapError('ids must fit in int64')
        ids = ids.astype(np.int64)
        positions = np.asarray(self.positions, dtype=np.float64)
        if positions.size == 0:
            positions = positions.reshape(0, 3)
        if positions.shape != (len(ids), 3):
            raise MapError(f'positions must have shape ({len(ids)}, 3); got {positions.shape}')
        negative = np.flatnonzero(ids < 0)
        if len(negative):
            raise MapError(f'ids[{negative[0]}] is {ids[negative[0]]}; ids must be >= 0')
        bad = np.argwhere(~np.isfinite(positions))
        if len(bad):
            row, axis = bad[0]
            raise MapError(f'positions[{row}] (id {ids[row]}, {_AXES[axis]}) is '
                           f'{positions[row, axis]}')
        order = np.argsort(ids, kind='stable')
        ids, positions = ids[order], positions[order]
        repeated = np.flatnonzero(ids[1:] == ids[:-1])
        if len(repeated):
            raise MapError(f'id {ids[repeated[0]]} appears more than once')
        if not isinstance(self.frame_id, str) or not self.frame_id:
            raise MapError(f'frame_id must be a non-empty str; got {self.frame_id!r}')
        tags = tuple(self.tags)
        for tag in tags:
            if not isinstance(tag, TagDefinition):
                raise MapError(f'tags must hold TagDefinition; got {type(tag).__name__}')
            index, found = _lookup(ids, tag.landmark_ids)
            if not found.all() or not np.allclose(positions[index], tag.landmark_positions,
                                                  rtol=0.0, atol=1e-9):
                raise MapError(f'tag {tag.tag_id}: its five landmarks are not in the map at '
                               f'the positions its pose and size give')
        anonymous = np.asarray(self.anonymous_ids)
        if anonymous.size == 0:
            anonymous = np.zeros(0, dtype=np.int64)
        if anonymous.ndim != 1 or anonymous.dtype.kind not in 'iu':
            raise MapError('anonymous_ids must be a 1-D integer array')
        anonymous = np.unique(anonymous.astype(np.int64))
        if len(anonymous) != np.asarray(self.anonymous_ids).size:
            raise MapError('anonymous_ids lists an id twice')
        missing = anonymous[~np.isin(anonymous, ids)]
        if len(missing):
            raise MapError(f'anonymous id {missing[0]} is not a landmark of the map')
        object.__setattr__(self, 'ids', _frozen(ids))
        object.__setattr__(self, 'positions', _frozen(positions))
        object.__setattr__(self, 'tags', tags)
        object.__setattr__(self, 'anonymous_ids', _frozen(anonymous))

    @property
    def has_anonymous(self) -> bool:
        """Return True when some landmarks are detected without ids."""
        return len(self.anonymous_ids) > 0

    def __len__(self) -> int:
        """Return the number of landmarks (tag points included)."""
        return len(self.ids)

    def lookup(self, ids: Any) -> tuple:
        """
        Return (index int64, found bool) for query ids; index is -1 where not found.

        O(k log m) for k queries against m landmarks (binary search on the sorted ids).
        """
        query = np.asarray(ids)
        if query.size == 0:
            query = np.zeros(0, dtype=np.int64)
        return _lookup(self.ids, query.astype(np.int64).reshape(-1))

    @classmethod
    def from_parameters(cls, ids: Any, positions: Any, tag_ids: Any = (), tag_sizes: Any = (),
                        tag_poses: Any = (), *, frame_id: str = 'map',
                        min_landmarks: int = 1, anonymous_ids: Any = (),
                        all_anonymous: bool = False) -> 'LandmarkMap':
        """
        Build a map from the flat ROS parameters, naming the bad entry on refusal.

        ``positions`` holds 3 values per id, ``tag_sizes`` 1 and ``tag_poses`` 7 per tag
        (x, y, z, qx, qy, qz, qw). ``anonymous_ids`` / ``all_anonymous``: which landmarks
        are detected without ids (see the class). Raise MapError on any inconsistency, or
        when fewer than ``min_landmarks`` landmarks (tag points included) result.
        """
        ids = _integers(ids, 'landmarks.ids')
        positions = _reals(positions, 'landmarks.positions')
        _expect_length(positions, 3, len(ids), 'landmarks.positions', 'per id', 'ids')
        for index, value in enumerate(positions):
            if not math.isfinite(value):
                raise MapError(f'landmarks.positions[{index}] (id {ids[index // 3]}, '
                               f'{_AXES[index % 3]}) is {value}')
        for index, value in enumerate(ids):
            if not 0 <= value <= _MAX_ID:
                raise MapError(f'landmarks.ids[{index}] is {value}; ids must be >= 0')
        tags = _tags_from_parameters(tag_ids, tag_sizes, tag_poses)
        sources = {}
        for index, value in enumerate(ids):
            _claim(sources, value, f'landmarks.ids[{index}]')
        all_ids = list(ids)
        all_positions = [np.reshape(positions, (-1, 3))]
        for tag in tags:
            for k, value in enumerate(tag.landmark_ids.tolist()):
                _claim(sources, value, f'tag {tag.tag_id} {TAG_POINT_NAMES[k]}')
            all_ids.extend(tag.landmark_ids.tolist())
            all_positions.append(tag.landmark_positions)
        if len(all_ids) < min_landmarks:
            raise MapError(f'the map has {len(all_ids)} landmarks; at least {min_landmarks} '
                           f'required')
        if not isinstance(all_anonymous, (bool, np.bool_)):
            raise MapError(f'landmarks.all_anonymous is {all_anonymous!r}; expected true or '
                           'false')
        listed = _integers(anonymous_ids, 'landmarks.anonymous_ids')
        if all_anonymous and listed:
            raise MapError('give landmarks.all_anonymous or landmarks.anonymous_ids, not both')
        known = set(all_ids)
        for index, value in enumerate(listed):
            if value not in known:
                raise MapError(f'landmarks.anonymous_ids[{index}] is {value}, which is not a '
                               'landmark of the map')
        if len(set(listed)) != len(listed):
            raise MapError('landmarks.anonymous_ids lists an id twice')
        return cls(np.asarray(all_ids, dtype=np.int64).reshape(-1),
                   np.concatenate(all_positions).reshape(-1, 3), frame_id=frame_id,
                   tags=tuple(tags),
                   anonymous_ids=list(all_ids) if all_anonymous else listed)

    @classmethod
    def from_params_file(cls, path: str, node_name: str = 'localizer', *,
                         min_landmarks: int = 1) -> 'LandmarkMap':
        """
        Load the map parameters of ``node_name`` from a ROS 2 params YAML file.

        Like the node itself, insist that every double parameter holds floats: ROS 2
        refuses ``positions: [0, 1.5, 2]`` (mixed) or ``[0, 1, 2]`` (an integer array).
        """
        params = load_params_file(path, node_name)
        for name in ('landmarks.positions', 'tags.sizes', 'tags.poses'):
            for index, value in enumerate(_as_list(params.get(name, ()), name)):
                if isinstance(value, int) and not isinstance(value, bool):
                    raise MapError(f'{path}: {name}[{index}] is {value} (an integer); write '
                                   f'{value}.0 - a ROS 2 double array holds only floats')
        frame_id = params.get('map_frame', 'map')
        if not isinstance(frame_id, str):
            raise MapError(f'{path}: map_frame is {frame_id!r}; expected a string')
        try:
            return cls.from_parameters(
                params.get('landmarks.ids', ()), params.get('landmarks.positions', ()),
                params.get('tags.ids', ()), params.get('tags.sizes', ()),
                params.get('tags.poses', ()), frame_id=frame_id, min_landmarks=min_landmarks,
                anonymous_ids=params.get('landmarks.anonymous_ids', ()),
                all_anonymous=params.get('landmarks.all_anonymous', False))
        except MapError as error:
            raise MapError(f'{path}: {error}') from None


def load_params_file(path: str, node_name: str = 'localizer') -> dict:
    """
    Return the parameters a ROS 2 params YAML file gives ``node_name``, dotted and flat.

    Sections apply in file order (later ones win), as rcl does: ``/**``, the bare node
    name, ``/ns/node_name``, nested ``ns: {node_name: ...}`` and ``*``/``**`` wildcards. A
    ``node_name`` without a leading '/' matches in any namespace. Nested dicts under
    ``ros__parameters`` become dotted names (``landmarks: {ids: ...}`` -> ``landmarks.ids``).
    """
    try:
        with open(path, encoding='utf-8') as stream:
            text = stream.read()
    except UnicodeDecodeError as error:
        raise MapError(f'{path}: not UTF-8 text: {error}') from None
    try:
        tree = safe_load(text)
    except yaml.YAMLError as error:
        raise MapError(f'{path}: not valid YAML: {error}') from None
    if not isinstance(tree, dict):
        raise MapError(f'{path}: expected a mapping of node names to ros__parameters')
    params: dict = {}
    seen = []
    try:
        for section, values in _sections(tree, ''):
            seen.append(section)
            if not isinstance(values, dict):
                raise MapError(f'{path}: {section}: ros__parameters must be a mapping')
            if _node_matches(section, node_name):
                params.update(_flatten(values, ''))
    except RecursionError:
        raise MapError(f'{path}: the YAML nests too deeply (a recursive alias?)') from None
    if not any(_node_matches(section, node_name) for section in seen):
        raise MapError(f'{path}: no ros__parameters for node {node_name!r}; sections: '
                       f'{seen or "none"}')
    return params


def write_params_file(path: str, landmark_map: LandmarkMap, node_name: str = '/**',
                      extra: Optional[Mapping[str, Any]] = None) -> None:
    """
    Write ``landmark_map`` as a ROS 2 params file, atomically (temp, fsync, os.replace).

    Landmarks that came from tags are written back as ``tags.*``; empty arrays are left out
    (ROS 2 cannot type an empty YAML list). ``extra`` adds parameters (dotted names or
    nested dicts) next to the map's; a clash with a map parameter raises MapError. If
    anything fails the previous file is left untouched and no temp file remains.
    """
    tag_ids = {int(i) for tag in landmark_map.tags for i in tag.landmark_ids}
    plain = ~np.isin(landmark_map.ids, np.asarray(sorted(tag_ids), dtype=np.int64))
    params: dict = {'map_frame': landmark_map.frame_id}
    if plain.any():
        params['landmarks.ids'] = landmark_map.ids[plain].tolist()
        params['landmarks.positions'] = landmark_map.positions[plain].reshape(-1).tolist()
    if landmark_map.tags:
        params['tags.ids'] = [tag.tag_id for tag in landmark_map.tags]
        params['tags.sizes'] = [tag.size for tag in landmark_map.tags]
        params['tags.poses'] = [float(v) for tag in landmark_map.tags
                                for v in (*tag.position, *tag.quaternion)]
    if landmark_map.has_anonymous:
        if len(landmark_map.anonymous_ids) == len(landmark_map.ids):
            params['landmarks.all_anonymous'] = True
        else:
            params['landmarks.anonymous_ids'] = landmark_map.anonymous_ids.tolist()
    for name, value in _flatten(dict(extra or {}), '').items():
        if name in params or any(key.startswith(name + '.') for key in params):
            raise MapError(f'extra parameter {name!r} clashes with a map parameter')
        params[name] = value
    document = {node_name: {'ros__parameters': _nest(params)}}
    with atomic_write(path) as stream:
        stream.write(f'# Landmark map: {len(landmark_map)} landmarks '
                     f'({len(landmark_map.tags)} tags) in frame '
                     f"'{landmark_map.frame_id}'. Written by uncal_localizer.\n")
        safe_dump(document, stream, sort_keys=False, default_flow_style=None, width=99)


def _lookup(sorted_ids: np.ndarray, query: np.ndarray) -> tuple:
    """Binary-search ``query`` in ``sorted_ids``: (index or -1, found)."""
    if len(sorted_ids) == 0:
        return np.full(len(query), -1, dtype=np.int64), np.zeros(len(query), dtype=bool)
    index = np.minimum(np.searchsorted(sorted_ids, query), len(sorted_ids) - 1)
    found = sorted_ids[index] == query
    return np.where(found, index, -1).astype(np.int64), found


def _tags_from_parameters(tag_ids: Any, tag_sizes: Any, tag_poses: Any) -> list:
    """Validate the flat tags.* parameters and return TagDefinitions."""
    tag_ids = _integers(tag_ids, 'tags.ids')
    sizes = _reals(tag_sizes, 'tags.sizes')
    poses = _reals(tag_poses, 'tags.poses')
    _expect_length(sizes, 1, len(tag_ids), 'tags.sizes', 'per tag', 'tags')
    _expect_length(poses, 7, len(tag_ids), 'tags.poses', 'per tag', 'tags')
    first_index = {}
    for index, tag_id in enumerate(tag_ids):
        if not 0 <= tag_id <= _MAX_TAG_ID:
            raise MapError(f'tags.ids[{index}] is {tag_id}; tag ids must be in 0..{_MAX_TAG_ID}')
        if tag_id in first_index:
            raise MapError(f'tag {tag_id} appears twice: tags.ids[{first_index[tag_id]}] and '
                           f'tags.ids[{index}]')
        first_index[tag_id] = index
    tags = []
    for index, tag_id in enumerate(tag_ids):
        size = sizes[index]
        if not math.isfinite(size) or size <= 0.0:
            raise MapError(f'tags.sizes[{index}] (tag {tag_id}) is {size}; tag sizes must be '
                           f'> 0 metres')
        pose = poses[7 * index:7 * index + 7]
        for offset, value in enumerate(pose):
            if not math.isfinite(value):
                raise MapError(f'tags.poses[{7 * index + offset}] (tag {tag_id}, '
                               f'{_POSE_NAMES[offset]}) is {value}')
        norm = math.sqrt(sum(q * q for q in pose[3:]))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise MapError(f'tags.poses[{7 * index + 3}:{7 * index + 7}] (tag {tag_id}) '
                           f'quaternion has norm {norm:.6g}; expected 1 within '
                           f'{QUATERNION_TOLERANCE:g} (qx, qy, qz, qw)')
        tags.append(TagDefinition(tag_id, size, np.array(pose[:3]), np.array(pose[3:])))
    return tags


def _claim(sources: dict, landmark_id: int, source: str) -> None:
    """Record where ``landmark_id`` comes from, refusing a second source."""
    if landmark_id in sources:
        raise MapError(f'id {landmark_id} appears twice: {sources[landmark_id]} and {source}')
    sources[landmark_id] = source


def _expect_length(values: list, per: int, count: int, name: str, unit: str,
                   things: str) -> None:
    """Refuse a flat list whose length is not ``per`` values for each of ``count`` things."""
    if len(values) != per * count:
        raise MapError(f'{name} has {len(values)} values; expected {per} {unit} for {count} '
                       f'{things} = {per * count}')


def _as_list(values: Any, name: str) -> list:
    """Return a parameter value (list, tuple, array.array, ndarray, None) as a list."""
    if values is None:
        return []
    if isinstance(values, (str, bytes, Mapping)) or not isinstance(values, Iterable):
        raise MapError(f'{name} is {values!r}; expected a list')
    return list(np.asarray(values).tolist() if isinstance(values, np.ndarray) else values)


def _integers(values: Any, name: str) -> list:
    """Return the parameter as a list of Python ints, naming any non-integer entry."""
    result = []
    for index, value in enumerate(_as_list(values, name)):
        if not _is_int(value):
            raise MapError(f'{name}[{index}] is {value!r}; expected an integer')
        result.append(int(value))
    return result


def _reals(values: Any, name: str) -> list:
    """Return the parameter as a list of Python floats, naming any non-number entry."""
    result = []
    for index, value in enumerate(_as_list(values, name)):
        if not _is_real(value):
            raise MapError(f'{name}[{index}] is {value!r}; expected a number')
        result.append(float(value))
    return result


def _sections(tree: dict, prefix: str) -> Iterable:
    """Yield (node path, ros__parameters) for every section, following nested namespaces."""
    for key, value in tree.items():
        if key == 'ros__parameters':
            yield prefix or '/', value
        elif isinstance(value, dict):
            yield from _sections(value, prefix + '/' + str(key).strip('/'))


def _node_matches(section: str, node_name: str) -> bool:
    """
    Say whether a section path (with * and ** wildcards) applies to ``node_name``.

    A relative ``node_name`` has an unknown namespace: any leading part of the pattern may
    stand for it.
    """
    pattern = [token for token in section.strip('/').split('/') if token]
    name = [token for token in node_name.strip('/').split('/') if token]
    if node_name.startswith('/'):
        return _tokens_match(pattern, name)
    return any(_tokens_match(pattern[cut:], name) for cut in range(len(pattern) + 1))


def _tokens_match(pattern: list, name: list) -> bool:
    """Glob-match node path tokens: ``**`` spans any number of tokens, ``*`` one token."""
    if not pattern:
        return not name
    if pattern[0] == '**':
        return any(_tokens_match(pattern[1:], name[skip:]) for skip in range(len(name) + 1))
    return bool(name) and fnmatch.fnmatchcase(name[0], pattern[0]) and _tokens_match(
        pattern[1:], name[1:])


def _flatten(values: Mapping, prefix: str) -> dict:
    """Flatten nested mappings into dotted parameter names."""
    flat = {}
    for key, value in values.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def _nest(params: Mapping) -> dict:
    """Turn dotted parameter names back into the nested mapping ROS params files use."""
    tree: dict = {}
    for name, value in params.items():
        node = tree
        *parents, leaf = name.split('.')
        for parent in parents:
            node = node.setdefault(parent, {})
        node[leaf] = value
    return tree


def _is_int(value: Any) -> bool:
    """Say whether ``value`` is a Python or numpy integer, bool excluded."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_real(value: Any) -> bool:
    """Say whether ``value`` is a real number (int or float, numpy too), bool excluded."""
    return isinstance(value, (numbers.Real, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_))


def _frozen(array: np.ndarray) -> np.ndarray:
    """Return a read-only copy, so a frozen dataclass cannot be changed through its arrays."""
    array = np.array(array, copy=True)
    array.setflags(write=False)
    return array
