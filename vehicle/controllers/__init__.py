"""Tracking controllers behind one step interface (see `base.py`)."""

from wavedrive.vehicle.controllers.base import Controller, make, names, tracking_errors

__all__ = ["Controller", "make", "names", "tracking_errors"]
