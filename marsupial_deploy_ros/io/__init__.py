"""Input and output of bags and files: rosbag2/MCAP recordings, bounded file reading, value files."""
