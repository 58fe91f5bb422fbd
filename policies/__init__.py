"""LeRobot policy plugins (installed as lerobot_p3po.policies): p3po/, laid out as LeRobot's own
policies are (configuration, modeling, processor)."""
