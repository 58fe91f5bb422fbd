"""The simulations P3-PO is evaluated in, one package each: `xarm` (our XarmLift sim) and
`metaworld` (LeRobot's own MetaWorld env, plus its depth variant `metaworld_rgbd`).

A sim package holds its LeRobot EnvConfig (`config`, registered as `--env.type=...` when the
package is imported, without importing MuJoCo), the gymnasium env with ground-truth landmarks
(`env`) and a scripted expert for demonstrations (`expert`). `record` writes any sim's expert
demonstrations as a LeRobotDataset; `oracle` is the ground-truth keypoint source of both.
"""
