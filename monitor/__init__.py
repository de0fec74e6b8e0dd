"""Condition monitoring: motion radius, 1X orbits in the rotating frame, persistent-contact detection, alarms."""
