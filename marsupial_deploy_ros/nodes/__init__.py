"""ROS 2 nodes of the package, one module per node, each a module-level class."""
