"""MCAP logs, in one place: record reader, ROS 2 message definitions and CDR decoding, pose
message kinds, the source that turns a file into a pose track, and the writer of test logs."""
