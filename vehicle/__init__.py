"""The vehicle side: trajectory module, tracking controllers, actuator backends, the vehicle process."""
