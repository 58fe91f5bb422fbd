"""The simulations P3-PO is evaluated in, one package each (xarm now; LeRobot's MetaWorld next).

A sim package holds its LeRobot EnvConfig (`config`, registered as `--env.type=...` when the
package is imported, without importing MuJoCo), the gymnasium env (`env`), a scripted expert for
demonstrations (`expert`) and its ground-truth keypoint oracle (`oracle`). `record` writes any
sim's expert demonstrations as a LeRobotDataset.
"""
