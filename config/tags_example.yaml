# Example landmark map made only of 4 AprilTags (or ArUco markers), one per wall of a
# 6 m x 6 m room, 2.5 m high: origin at the south-west floor corner, x east, y north,
# z up. A ROS 2 parameters file; see landmarks.yaml for the general format.
#
#   tags.ids    tag ids T (integers >= 0, unique). Tag T gives landmarks 10*T + k:
#               k = 0 the centre, k = 1..4 the corners top-left, top-right,
#               bottom-right, bottom-left as seen by someone facing the printed tag
#               (OpenCV ArUco order; the AprilTag adapter reorders its corners to it).
#   tags.sizes  edge length of the black border, metres, one per tag.
#   tags.poses  x, y, z, qx, qy, qz, qw per tag (7 values): the pose of the tag frame
#               in map_frame. Tag frame: origin at the tag centre, x to the viewer's
#               right, y up, z out of the printed face toward the viewer. Quaternions
#               must have unit norm (within 1e-3; they are then normalised).
#
# For an upright tag on a wall, z points into the room and y points up, so e.g. a tag
# on the west wall (facing east, +x) has rotation columns x = +y, y = +z, z = +x,
# which is the quaternion (0.5, 0.5, 0.5, 0.5).
# A pose (x, y, z) below is the tag centre, 1.5 m above the floor in mid-wall.
/**:
  ros__parameters:
    map_frame: map
    tags:
      ids: [0, 1, 2, 3]
      sizes: [0.2, 0.2, 0.2, 0.3]
      poses: [
        0.0, 3.0, 1.5, 0.5, 0.5, 0.5, 0.5,                # 0 west wall, facing east
        3.0, 6.0, 1.5, 0.70710678, 0.0, 0.0, 0.70710678,  # 1 north wall, facing south
        6.0, 3.0, 1.5, 0.5, -0.5, -0.5, 0.5,              # 2 east wall, facing west
        3.0, 0.0, 1.2, 0.0, 0.70710678, 0.70710678, 0.0   # 3 south wall, facing north
      ]
