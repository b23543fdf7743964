"""Input and output of bags and files: rosbag2/MCAP recordings, bounded file reading, value files,
scenario files and the prior/hazard texts that name a file or hold YAML/JSON (the core's input)."""
