"""What evaedge writes and reads besides events: flows.h5, flows.mcap (ROS 2), flow videos and
pictures."""
