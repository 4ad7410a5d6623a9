"""The operator side: input devices, driver models, wave leader, display, the operator process."""
