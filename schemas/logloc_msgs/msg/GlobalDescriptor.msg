# A global image descriptor that logloc computed for one camera image.
# Written to <camera namespace>/logloc/descriptor with the image's log time.

# Copied from the image: its header stamp and frame_id.
std_msgs/Header header

# The image topic the descriptor was computed from.
string source_topic

# Method id: the method's name and a hash of its weights or fitted state,
# e.g. "densevlad@3fa2c1d09b". Descriptors are comparable only when this is equal.
string method

# The distance descriptors of this method are compared with: "l1" or "l2".
string metric

# Number of elements in data.
uint32 dim

# The descriptor.
float32[] data
