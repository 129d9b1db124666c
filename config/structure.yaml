# The structure node's parameters, keyed by node name (`structure` in any namespace).
#   ros2 launch uncal_localizer structure.launch.py params_file:=structure.yaml
# Every parameter is listed by `ros2 run uncal_localizer structure --help`.
structure:
  ros__parameters:
    map_frame: map
    map_file: ''                # where ~/save_map, the autosave and SIGINT write the map
    state_file: ''              # keyframes kept across restarts (npz)
    model: free                 # free, shared or calibrated
    min_views: 3
    autostart: true
