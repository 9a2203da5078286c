# Local features of one map image, for 6-DoF refinement (logloc.refine).
# Written to <camera namespace>/logloc/local_features with the image's log time.

# The image's header: its stamp and frame_id.
std_msgs/Header header

# The image topic the features were extracted from.
string source_topic

# Extractor id, e.g. "sift-opencv" (8-bit SIFT, compared as RootSIFT).
string extractor

# Number of keypoints, N.
uint32 count

# Keypoint pixel coordinates in the image, x0 y0 x1 y1 ... (2N values; pixel centres at
# integers, origin at the top-left pixel's centre).
float32[] keypoints

# Descriptors, 128 bytes per keypoint in keypoint order (128N values).
uint8[] descriptors

# Index of each keypoint's 3-D point in the camera's <namespace>/logloc/map_points cloud
# (N values; -1: none). Empty in a fleet part file, before the merge triangulates.
int32[] point_ids

# World points from the log's depth stream, x y z per keypoint (3N values, NaN where the
# image has no depth there). Only in fleet part files, where the merge turns them into
# map_points; empty in a map.
float32[] depth_points
