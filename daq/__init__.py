"""Data acquisition: sources (rig bus stream, UDP frames, MCAP replay), calibration, sensor checks, recording."""
