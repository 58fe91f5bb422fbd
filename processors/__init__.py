"""The dataset processor (installed as lerobot_p3po.processors): `propagate` turns one annotation
into keypoint columns on every frame of a LeRobotDataset (paper §IV-A), written as a new dataset."""
