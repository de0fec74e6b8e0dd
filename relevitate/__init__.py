"""Re-levitation supervisors (PSSC, SMC): bounded, time-limited commands to the AMB controller."""
