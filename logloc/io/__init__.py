"""Log I/O: readers, image decoding, poses, writers."""
