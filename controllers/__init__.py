"""Control laws, kinematics of the bending section, hysteresis compensation, tuning."""
