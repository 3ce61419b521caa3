"""The motion platform as physics: Stewart geometry and kinematics, leg limits, pose estimation."""
