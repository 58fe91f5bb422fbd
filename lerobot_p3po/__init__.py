"""lerobot-p3po: P3-PO (Prescriptive Point Priors for Policies) for LeRobot."""

__version__ = "0.1.0"
