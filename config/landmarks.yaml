# Landmark map for the uncal_localizer node: a ROS 2 parameters file.
#
# Load it with `ros2 run uncal_localizer localizer --ros-args --params-file landmarks.yaml`
# (or `parameters=[...]` in a launch file). `/**` applies the parameters to every node;
# write the node name (`localizer:` or `/my_ns/localizer:`) instead to target one node.
#
# Format (all values in metres, in the frame named by map_frame):
#   landmarks.ids        integer landmark ids, each >= 0 and unique
#   landmarks.positions  flat x, y, z per id, in the same order: 3 values per id
#   tags.ids / tags.sizes / tags.poses   optional fiducial tags, see below and
#                                        tags_example.yaml
# Write every position with a decimal point (1.0, not 1): ROS 2 refuses a double
# array that holds integers. Leave a list out rather than writing it empty ([]).
#
# The detector must report the same ids (PointCloud2 field `id`, AprilTag 10*T + k,
# or Detection2D class_id). The camera needs at least 6 visible landmarks that are
# not all on one plane when its internals are fully unknown (model: free), so every
# wall below also has points on furniture standing out from it.
#
# This example: a 6 m x 6 m room, 2.5 m high; origin at the south-west floor corner,
# x east, y north, z up. 24 landmarks, 6 per wall: 4 on the wall at different heights
# and 2 on furniture 0.8 - 1.2 m in front of it.
/**:
  ros__parameters:
    map_frame: map
    landmarks:
      ids: [1, 2, 3, 4, 5, 6,
            7, 8, 9, 10, 11, 12,
            13, 14, 15, 16, 17, 18,
            19, 20, 21, 22, 23, 24]
      positions: [
        0.0, 1.0, 0.4,    # 1  west wall (x = 0)
        0.0, 2.5, 1.8,    # 2  west wall
        0.0, 4.0, 0.9,    # 3  west wall
        0.0, 5.2, 2.3,    # 4  west wall
        0.8, 1.8, 0.75,   # 5  desk corner in front of the west wall
        1.1, 4.6, 1.4,    # 6  shelf top in front of the west wall
        1.2, 6.0, 2.1,    # 7  north wall (y = 6)
        2.7, 6.0, 0.5,    # 8  north wall
        4.1, 6.0, 1.5,    # 9  north wall
        5.3, 6.0, 0.3,    # 10 north wall
        2.0, 5.1, 1.0,    # 11 cabinet in front of the north wall
        4.6, 5.4, 2.0,    # 12 lamp in front of the north wall
        6.0, 5.0, 1.2,    # 13 east wall (x = 6)
        6.0, 3.6, 2.4,    # 14 east wall
        6.0, 2.2, 0.6,    # 15 east wall
        6.0, 0.8, 1.9,    # 16 east wall
        5.2, 4.2, 0.45,   # 17 bench in front of the east wall
        5.0, 1.5, 1.1,    # 18 table edge in front of the east wall
        4.8, 0.0, 0.8,    # 19 south wall (y = 0)
        3.3, 0.0, 2.2,    # 20 south wall
        1.9, 0.0, 1.3,    # 21 south wall
        0.7, 0.0, 0.2,    # 22 south wall
        3.9, 0.9, 1.6,    # 23 shelf in front of the south wall
        1.4, 1.2, 0.9     # 24 chair back in front of the south wall
      ]
    # Fiducial tags may be added beside (or instead of) the landmarks above. Tag T
    # becomes 5 landmarks: 10*T (centre) and 10*T+1 .. 10*T+4 (corners top-left,
    # top-right, bottom-right, bottom-left as seen facing the tag). These ids share the
    # id space with landmarks.ids and must not clash (tag 2 would give 20..24 and
    # clash with the ids above, so the example uses tags 50 and 51).
    # tags:
    #   ids: [50, 51]
    #   sizes: [0.16, 0.16]          # black-border edge length, metres
    #   poses: [                     # x, y, z, qx, qy, qz, qw: tag frame in map_frame
    #     0.0, 3.0, 1.5, 0.5, 0.5, 0.5, 0.5,               # on the west wall, facing east
    #     3.0, 6.0, 1.5, 0.70710678, 0.0, 0.0, 0.70710678  # on the north wall, facing south
    #   ]
