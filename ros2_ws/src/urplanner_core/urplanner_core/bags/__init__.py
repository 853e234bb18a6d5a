"""rosbag2 bags in MCAP storage: a kill-safe writer, a tolerant reader and the analysis.

Pure Python (rosbags, mcap); no ROS imports. The ROS nodes hand serialized CDR bytes in.
"""
