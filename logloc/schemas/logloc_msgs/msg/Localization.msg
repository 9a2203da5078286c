# The map images that a query image was matched to by descriptor retrieval.
# Written to <camera namespace>/logloc/localization with the query image's log time.

# The query image's header: its stamp and frame_id.
std_msgs/Header header

# The query image topic.
string source_topic

# Name of the map camera whose images were searched.
string map_camera

# Header stamps of the top-k map images, best (smallest distance) first.
builtin_interfaces/Time[] matched_stamps

# Descriptor distance to each matched map image, in the same order (ascending).
float32[] distances

# World-frame camera centre of each matched map image, in the same order, so that
# recall@N can be computed from the localized log alone.
geometry_msgs/Point[] matched_positions

# How much the best match stands out, 0..1: 1 - distances[0] / distances[1]
# (Lowe's ratio test as a score). 0 when the two best are equally close, near 1 when the
# best is much closer than the runner-up; 0 when there are fewer than two matches or
# distances[1] is 0.
float32 confidence

# Method id of the descriptors matched, as in GlobalDescriptor.method.
string method

# 6-DoF refinement (logloc.refine): whether the written pose is the refined one (false: the
# retrieval pose), the RANSAC inliers, the 2-D–3-D correspondences tried, and the inliers'
# RMS reprojection error in pixels (NaN when no pose was estimated). Localized logs written
# before these fields existed end at "method"; readers take them as not refined.
bool refined
uint32 inliers
uint32 correspondences
float32 reprojection_error

# Sequence matching (localize --sequence N): the query frames in the window, 0 when the
# image was matched alone.
uint32 sequence_length

# The best sequence's mean normalised distance along its path (lower is better; 0 is an
# average place, about -1 or below a path that stands out along the whole window); 0 when
# sequence_length is 0. Unlike confidence, it weighs the whole window, not one image.
float32 sequence_score
