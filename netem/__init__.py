"""The delay-injecting Zenoh bridge and the delay-injection experiments."""
