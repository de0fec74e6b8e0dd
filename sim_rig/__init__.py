"""The simulated rig: FE rotor, nonlinear AMBs with PID, touchdown contact, shock; analytic steady rub; rig node."""
