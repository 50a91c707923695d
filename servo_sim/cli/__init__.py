"""servo_sim."""
