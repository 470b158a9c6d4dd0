"""The ROS 2 layer (node, message conversions, demo client); it imports the core and viz only."""
