"""Tracking controllers behind one step interface (see `base.py`)."""
