"""Speaking ROS 2: the message mapping, the rosbag2 export and recorder, the bridge."""
