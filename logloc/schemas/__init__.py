"""Message definitions (ros2msg) that logloc embeds in the MCAP files it writes."""
