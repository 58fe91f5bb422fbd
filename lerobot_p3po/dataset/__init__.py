"""Dataset I/O: the keypoint columns `propagate` writes (`columns`), decoding an episode's frames
(`frames`), and the in-memory view of a keypoint dataset that P3-PO trains on (`training`)."""
