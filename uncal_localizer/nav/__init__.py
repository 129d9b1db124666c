"""What the localizer gives the navigation stack (ROS-free): outputs, map->odom, the TF tree."""
