# 6-DoF refinement of one query image that gave a pose (logloc.refine): whether the pose was
# believed and written to <camera namespace>/logloc/pose, or not (the retrieval pose was
# written instead) and why. Written to <camera namespace>/logloc/refinement with the query
# image's log time, only for query images whose refinement estimated a pose.

# The query image's header: its stamp and frame_id.
std_msgs/Header header

# true: the refined pose was written; false: it failed the checks, the retrieval pose was
# written, and reason says which check it failed (e.g. "too far from the map images it was
# refined from", "inliers not spread over the image", "too few inliers").
bool refined
string reason

# RANSAC inliers, 2-D–3-D correspondences and the inliers' RMS reprojection error (pixels).
uint32 inliers
uint32 correspondences
float32 reprojection_error

# Retrieved map images verified by local features, and the header stamp of the one with
# most verified inliers (zero when none was verified).
uint32 verified
builtin_interfaces/Time best_verified_stamp

# Metres from the estimated camera centre to the nearest map image it was refined from.
float32 distance_to_map
